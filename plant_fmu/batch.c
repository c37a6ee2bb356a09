/* The master's per-step FMI 2.0 calls over many instances in one call from Python
 * (plant_fmu/batch.py): the same calls in instance order, without a ctypes call each.
 * An instance may be of any FMU: its functions come as addresses, one per instance. */
#include <stddef.h>

typedef int (*DoStep)(void *component, double t, double h, int no_set_fmu_state_prior);
typedef int (*GetReal)(void *component, const unsigned int *refs, size_t n, double *values);

enum { WARNING = 1 }; /* fmi2Warning: a status above it is a failure */

/* fmi2DoStep(components[i], t, h, fmi2True) for i = 0 .. n-1.  Returns the index of the first
 * instance that failed (its status in *status; the later ones are not stepped), else -1. */
long batch_do_step(size_t n, void *const *components, void *const *do_step, double t, double h,
                   int *status) {
    for (size_t i = 0; i < n; i++) {
        int s = ((DoStep)do_step[i])(components[i], t, h, 1);
        if (s > WARNING) {
            *status = s;
            return (long)i;
        }
    }
    return -1;
}

/* fmi2GetReal(components[i], refs[i], counts[i], ...) for i = 0 .. n-1, the values one
 * instance after the other into `values`.  Returns as batch_do_step does. */
long batch_get_real(size_t n, void *const *components, void *const *get_real,
                    const unsigned int *const *refs, const size_t *counts, double *values,
                    int *status) {
    for (size_t i = 0; i < n; i++) {
        int s = ((GetReal)get_real[i])(components[i], refs[i], counts[i], values);
        if (s > WARNING) {
            *status = s;
            return (long)i;
        }
        values += counts[i];
    }
    return -1;
}
