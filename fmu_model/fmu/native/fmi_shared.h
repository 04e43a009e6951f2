/* What the FMI 2.0 and FMI 3.0 layers share: the build's start values. Included once by each layer (fmi2_cosimulation.c,
 * fmi3_cosimulation.c) after its build header, so everything here is static.
 *
 * The build header (fmi2_build.h or fmi3_build.h, written by `granbeam fmu build`) gives
 * gb_build_vr[] and gb_build_value[]: the start value of every settable variable, as in
 * the modelDescription.xml. */
#ifndef GB_FMI_SHARED_H
#define GB_FMI_SHARED_H

#include <stddef.h>

#include "beam_model.h"

/* The build's start values, applied after gb_create and after a reset. */
static gb_status gb_apply_build_starts(gb_model *model)
{
    size_t i;
    for (i = 0; i < sizeof gb_build_vr / sizeof gb_build_vr[0]; i++) {
        gb_status status;
        unsigned int vr = gb_build_vr[i];
        double value = gb_build_value[i];
        switch (gb_variable_kind(vr)) {
        case GB_KIND_REAL: status = gb_set_real(model, vr, value); break;
        case GB_KIND_INTEGER: status = gb_set_integer(model, vr, (int)value); break;
        case GB_KIND_BOOLEAN: status = gb_set_boolean(model, vr, value != 0.0); break;
        default: status = GB_ERROR; break;
        }
        if (status != GB_OK) {
            return status;
        }
    }
    return GB_OK;
}

#endif /* GB_FMI_SHARED_H */
