/* The FMI 2.0 FMU as one translation unit: the model (beam_*.c) and the FMI 2.0 layer
 * (fmi2_cosimulation.c) with internal linkage for everything but the fmi2* entry points,
 * so these sources compile and link beside another FMU's (define FMI2_FUNCTION_PREFIX,
 * e.g. -DFMI2_FUNCTION_PREFIX=GranularBeam_, to link them statically). The one file the
 * modelDescription's SourceFiles lists; compile it alone (the files it includes are
 * not compiled on their own). */
#if defined(__GNUC__)
#define GB_API static __attribute__((unused))
#else
#define GB_API static
#endif

#include "beam_system.c"
#include "beam_memory.c"
#include "beam_kernels.c"
#include "beam_solver.c"
#include "beam_model.c"
#include "fmi2_cosimulation.c"
