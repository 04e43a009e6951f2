/* The FMI 3.0 FMU as one translation unit: the model (beam_*.c) and the FMI 3.0 layer
 * (fmi3_cosimulation.c) with internal linkage for everything but the fmi3* entry points,
 * so these sources compile and link beside another FMU's (define FMI3_FUNCTION_PREFIX,
 * e.g. -DFMI3_FUNCTION_PREFIX=GranularBeam_, to link them statically). The one file the
 * FMU's sources/buildDescription.xml lists; compile it alone (the files it includes are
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
#include "fmi3_cosimulation.c"
