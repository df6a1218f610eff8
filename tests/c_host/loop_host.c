/* Closed loop of two native FMUs in a C process without Python: the controller and the plant.
 *
 * usage: loop_host PLANT_LIB PLANT_GUID PLANT_RES CONTROLLER_LIB CONTROLLER_GUID CONTROLLER_RES
 *                  VRS STEPS [P:VR=VALUE | C:VR=VALUE | CI:VR=VALUE ...]
 *   VRS = plant Vm, theta, alpha, controller theta, alpha, theta_ref, Vm, mode (8 value references,
 *   comma-separated).  P:/C: set a Real start value of the plant / controller, CI: an Integer of the
 *   controller.  Gauss-Seidel at 2 ms (controller on the fresh measurement, then the plant); prints
 *   "t theta alpha Vm mode" per step with %.17g.  Exit 0 at the end, 1 on an FMI error (printed).
 *   Portable: the same source runs the linux64 binaries and, cross-compiled with MinGW-w64, the win64
 *   ones (tests/test_windows.py).
 */
#include "host_common.h"

#define OK(call)                                                                                             \
    do {                                                                                                     \
        if ((call) > fmi2Warning) {                                                                          \
            printf("FAILED %s\n", #call);                                                                    \
            return 1;                                                                                        \
        }                                                                                                    \
    } while (0)

int main(int argc, char **argv)
{
    if (argc < 9) {
        fprintf(stderr, "usage: %s PLANT_LIB PLANT_GUID PLANT_RES CTRL_LIB CTRL_GUID CTRL_RES VRS STEPS [...]\n",
                argv[0]);
        return 2;
    }
    unsigned vr[8];
    if (sscanf(argv[7], "%u,%u,%u,%u,%u,%u,%u,%u", &vr[0], &vr[1], &vr[2], &vr[3], &vr[4], &vr[5], &vr[6],
               &vr[7]) != 8) {
        fprintf(stderr, "VRS: 8 value references\n");
        return 2;
    }
    long steps = atol(argv[8]);
    Fmu p, k;
    if (load_fmu(&p, argv[1]) || load_fmu(&k, argv[4])) return 2;
    fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
    p.c = p.instantiate("plant", fmi2CoSimulation, argv[2], argv[3], &cb, fmi2False, fmi2False);
    k.c = k.instantiate("controller", fmi2CoSimulation, argv[5], argv[6], &cb, fmi2False, fmi2False);
    if (!p.c || !k.c) {
        printf("FAILED fmi2Instantiate\n");
        return 1;
    }
    const double h = 0.002;
    OK(p.setup(p.c, fmi2False, 0.0, 0.0, fmi2False, 0.0));
    OK(k.setup(k.c, fmi2False, 0.0, 0.0, fmi2False, 0.0));
    OK(p.enter(p.c));
    OK(k.enter(k.c));
    for (int i = 9; i < argc; i++) {
        unsigned r;
        double v;
        if (sscanf(argv[i], "P:%u=%lf", &r, &v) == 2)
            OK(p.set_real(p.c, &r, 1, &v));
        else if (sscanf(argv[i], "CI:%u=%lf", &r, &v) == 2) {
            fmi2Integer iv = (fmi2Integer)v;
            OK(k.set_int(k.c, &r, 1, &iv));
        } else if (sscanf(argv[i], "C:%u=%lf", &r, &v) == 2)
            OK(k.set_real(k.c, &r, 1, &v));
        else {
            fprintf(stderr, "bad parameter %s\n", argv[i]);
            return 2;
        }
    }
    OK(p.exit_init(p.c));
    OK(k.exit_init(k.c));
    double y[2], u, ref = 0.0;
    fmi2Integer mode;
    for (long n = 0; n < steps; n++) {
        double t = n * h;
        OK(p.get_real(p.c, &vr[1], 2, y));
        OK(k.set_real(k.c, &vr[3], 2, y));
        OK(k.set_real(k.c, &vr[5], 1, &ref));
        OK(k.do_step(k.c, t, h, fmi2True));
        OK(k.get_real(k.c, &vr[6], 1, &u));
        OK(k.get_int(k.c, &vr[7], 1, &mode));
        printf("%.17g %.17g %.17g %.17g %d\n", t, y[0], y[1], u, (int)mode);
        OK(p.set_real(p.c, &vr[0], 1, &u));
        OK(p.do_step(p.c, t, h, fmi2True));
    }
    OK(k.terminate(k.c));
    OK(p.terminate(p.c));
    k.free_instance(k.c);
    p.free_instance(p.c);
    return 0;
}
