/* The floor of ``cosim bench``: the two FMUs of the comparison system stepped by the least a host can
 * do (no recording, no signals, no checks beyond the FMI status), to set the other engines against.
 *
 * usage: floor_host ORDER STEPS H  PLANT_LIB PLANT_GUID PLANT_RES  CONTROLLER_LIB CONTROLLER_GUID
 *                   CONTROLLER_RES  VRS  [P:VR=REAL | PI:VR=INT | C:VR=REAL | CI:VR=INT ...]
 *   ORDER: gauss-seidel or jacobi.  VRS: the plant's Vm, theta, alpha, theta_true, alpha_true and
 *   the controller's theta, alpha, Vm (8 value references, comma-separated).  Prints one JSON line:
 *   setup_s (load to the end of initialization), loop_s (the STEPS steps), teardown_s, steps and
 *   the plant's true state at t_N - h (final).  Exit 1 on an FMI error.
 */
#define _POSIX_C_SOURCE 199309L
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <math.h>
#include <time.h>

#include "fmi2Functions.h"

typedef struct {
    void *lib;
    fmi2Component c;
    fmi2SetRealTYPE *set_real;
    fmi2SetIntegerTYPE *set_int;
    fmi2GetRealTYPE *get_real;
    fmi2DoStepTYPE *do_step;
    fmi2TerminateTYPE *terminate;
    fmi2FreeInstanceTYPE *free_instance;
    fmi2EnterInitializationModeTYPE *enter;
    fmi2ExitInitializationModeTYPE *exit_init;
} Fmu;

static double now(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + 1e-9 * ts.tv_nsec;
}

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status, fmi2String category,
                   fmi2String message, ...)
{
    (void)env;
    va_list ap;
    va_start(ap, message);
    fprintf(stderr, "[%s] %s (status %d): ", category, name, (int)status);
    vfprintf(stderr, message, ap);
    fputc('\n', stderr);
    va_end(ap);
}

static const fmi2CallbackFunctions callbacks = {logger, calloc, free, NULL, NULL};

#define FAIL(...) do { fprintf(stderr, __VA_ARGS__); fputc('\n', stderr); exit(1); } while (0)
#define SYM(f, field, name) if (!((f)->field = (name##TYPE *)dlsym((f)->lib, #name))) FAIL("missing %s", #name)

static void open_fmu(Fmu *f, const char *path, const char *name, const char *guid, const char *res)
{
    if (!(f->lib = dlopen(path, RTLD_NOW | RTLD_LOCAL)))
        FAIL("cannot load %s: %s", path, dlerror());
    fmi2InstantiateTYPE *inst;
    fmi2SetupExperimentTYPE *setup;
    SYM(f, set_real, fmi2SetReal);
    SYM(f, set_int, fmi2SetInteger);
    SYM(f, get_real, fmi2GetReal);
    SYM(f, do_step, fmi2DoStep);
    SYM(f, terminate, fmi2Terminate);
    SYM(f, free_instance, fmi2FreeInstance);
    SYM(f, enter, fmi2EnterInitializationMode);
    SYM(f, exit_init, fmi2ExitInitializationMode);
    if (!(inst = (fmi2InstantiateTYPE *)dlsym(f->lib, "fmi2Instantiate")) ||
        !(setup = (fmi2SetupExperimentTYPE *)dlsym(f->lib, "fmi2SetupExperiment")))
        FAIL("missing fmi2Instantiate or fmi2SetupExperiment in %s", path);
    if (!(f->c = inst(name, fmi2CoSimulation, guid, res, &callbacks, fmi2False, fmi2False)))
        FAIL("fmi2Instantiate failed for %s", name);
    if (setup(f->c, fmi2False, 0.0, 0.0, fmi2False, 0.0) > fmi2Warning)
        FAIL("fmi2SetupExperiment failed for %s", name);
}

int main(int argc, char **argv)
{
    if (argc < 11)
        FAIL("usage: floor_host ORDER STEPS H PLANT_LIB PLANT_GUID PLANT_RES CONTROLLER_LIB CONTROLLER_GUID "
             "CONTROLLER_RES VRS [P:VR=V | PI:VR=V | C:VR=V | CI:VR=V ...]");
    int jacobi = strcmp(argv[1], "jacobi") == 0;
    long steps = atol(argv[2]);
    double h = atof(argv[3]);
    unsigned vr[8];
    if (sscanf(argv[10], "%u,%u,%u,%u,%u,%u,%u,%u", &vr[0], &vr[1], &vr[2], &vr[3], &vr[4], &vr[5], &vr[6],
               &vr[7]) != 8)
        FAIL("VRS: 8 value references expected, got %s", argv[10]);
    double t0 = now();
    Fmu p, c;
    open_fmu(&p, argv[4], "plant", argv[5], argv[6]);
    open_fmu(&c, argv[7], "controller", argv[8], argv[9]);
    for (int i = 11; i < argc; i++) {
        char who[4] = {0};
        unsigned ref;
        char value[64];
        if (sscanf(argv[i], "%3[A-Z]:%u=%63s", who, &ref, value) != 3)
            FAIL("bad start value %s", argv[i]);
        Fmu *f = who[0] == 'P' ? &p : &c;
        fmi2Status st;
        if (who[1] == 'I') {
            fmi2Integer v = atoi(value);
            st = f->set_int(f->c, &ref, 1, &v);
        } else {
            fmi2Real v = atof(value);
            st = f->set_real(f->c, &ref, 1, &v);
        }
        if (st > fmi2Warning)
            FAIL("setting %s failed", argv[i]);
    }
    if (p.enter(p.c) > fmi2Warning || c.enter(c.c) > fmi2Warning)
        FAIL("fmi2EnterInitializationMode failed");
    const unsigned p_in = vr[0], p_out[2] = {vr[1], vr[2]}, c_in[2] = {vr[5], vr[6]}, c_out = vr[7];
    double meas[2], u = 0.0;
    if (p.get_real(p.c, p_out, 2, meas) > fmi2Warning || c.set_real(c.c, c_in, 2, meas) > fmi2Warning ||
        c.get_real(c.c, &c_out, 1, &u) > fmi2Warning || p.set_real(p.c, &p_in, 1, &u) > fmi2Warning)
        FAIL("initial exchange failed");
    if (p.exit_init(p.c) > fmi2Warning || c.exit_init(c.c) > fmi2Warning)
        FAIL("fmi2ExitInitializationMode failed");
    if (p.get_real(p.c, p_out, 2, meas) > fmi2Warning || c.get_real(c.c, &c_out, 1, &u) > fmi2Warning)
        FAIL("reading the initial outputs failed");
    double t1 = now(), final[2] = {0.0, 0.0};
    const unsigned p_true[2] = {vr[3], vr[4]};
    const long long h_ns = llround(h * 1e9);  /* the master's grid: t_k = k h in whole nanoseconds */
    for (long k = 0; k < steps; k++) {
        const double t = (double)(k * h_ns) / 1e9;
        h = (double)((k + 1) * h_ns) / 1e9 - t;
        if (k == steps - 1 && p.get_real(p.c, p_true, 2, final) > fmi2Warning)
            FAIL("fmi2GetReal failed at step %ld", k);
        if (jacobi) {  /* both on the outputs at t_k */
            if (c.set_real(c.c, c_in, 2, meas) > fmi2Warning || p.set_real(p.c, &p_in, 1, &u) > fmi2Warning ||
                c.do_step(c.c, t, h, fmi2True) > fmi2Warning || p.do_step(p.c, t, h, fmi2True) > fmi2Warning ||
                c.get_real(c.c, &c_out, 1, &u) > fmi2Warning || p.get_real(p.c, p_out, 2, meas) > fmi2Warning)
                FAIL("step %ld failed", k);
        } else {  /* the controller, then the plant with the voltage it just computed */
            if (c.set_real(c.c, c_in, 2, meas) > fmi2Warning || c.do_step(c.c, t, h, fmi2True) > fmi2Warning ||
                c.get_real(c.c, &c_out, 1, &u) > fmi2Warning || p.set_real(p.c, &p_in, 1, &u) > fmi2Warning ||
                p.do_step(p.c, t, h, fmi2True) > fmi2Warning || p.get_real(p.c, p_out, 2, meas) > fmi2Warning)
                FAIL("step %ld failed", k);
        }
    }
    double t2 = now();
    p.terminate(p.c);
    c.terminate(c.c);
    p.free_instance(p.c);
    c.free_instance(c.c);
    dlclose(p.lib);
    dlclose(c.lib);
    double t3 = now();
    printf("{\"setup_s\": %.9g, \"loop_s\": %.9g, \"teardown_s\": %.9g, \"total_s\": %.9g, \"steps\": %ld, "
           "\"final\": {\"theta_true\": %.17g, \"alpha_true\": %.17g}}\n",
           t1 - t0, t2 - t1, t3 - t2, t3 - t0, steps, final[0], final[1]);
    return 0;
}
