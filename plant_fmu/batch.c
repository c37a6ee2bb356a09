/* The master's per-step FMI 2.0 and 3.0 calls over many instances in one call from Python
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

/* The same over FMI 3.0 instances. */
typedef int (*DoStep3)(void *instance, double t, double h, _Bool no_set_fmu_state_prior,
                       _Bool *event_handling_needed, _Bool *terminate_simulation,
                       _Bool *early_return, double *last_successful_time);
typedef int (*GetFloat64)(void *instance, const unsigned int *refs, size_t n, double *values,
                          size_t n_values);

enum { TERMINATED = -1 }; /* *status of an instance that ended the simulation */

/* fmi3DoStep(instances[i], t, h, fmi3True, ...) for i = 0 .. n-1.  Returns as batch_do_step
 * does; an instance that sets terminateSimulation stops the batch too (*status TERMINATED). */
long batch3_do_step(size_t n, void *const *instances, void *const *do_step, double t, double h,
                    int *status) {
    for (size_t i = 0; i < n; i++) {
        _Bool event = 0, terminate = 0, early = 0;
        double last = 0.0;
        int s = ((DoStep3)do_step[i])(instances[i], t, h, 1, &event, &terminate, &early, &last);
        if (s > WARNING || terminate) {
            *status = s > WARNING ? s : TERMINATED;
            return (long)i;
        }
    }
    return -1;
}

/* fmi3GetFloat64 of refs[i][0..counts[i]) for i = 0 .. n-1, as batch_get_real. */
long batch3_get_float64(size_t n, void *const *instances, void *const *get_float64,
                        const unsigned int *const *refs, const size_t *counts, double *values,
                        int *status) {
    for (size_t i = 0; i < n; i++) {
        int s = ((GetFloat64)get_float64[i])(instances[i], refs[i], counts[i], values, counts[i]);
        if (s > WARNING) {
            *status = s;
            return (long)i;
        }
        values += counts[i];
    }
    return -1;
}
