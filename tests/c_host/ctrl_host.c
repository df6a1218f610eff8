/* Minimal FMI 2.0 co-simulation host for IHMPCController.fmu: a C process without Python.
 *
 * usage: ctrl_host LIBRARY GUID RESOURCE_URI VR_THETA,VR_ALPHA,VR_THETA_REF VR_VM [I:VR=VALUE | R:VR=VALUE ...]
 *        < inputs
 *   Instantiates the FMU from the shared LIBRARY, sets the listed Integer (I:) and Real (R:)
 *   parameters in initialization mode, then for each line "theta alpha theta_ref" of stdin sets
 *   the inputs, calls fmi2DoStep at 2 ms and prints "Vm" with %.17g.
 *   A call that returns more than fmi2Warning prints "FAILED <call> <status>"; the host then frees
 *   the instance (which must stay freeable after any error), prints "freed" and exits 0: exit
 *   status 0 means the host ran to the end without crashing.  Usage or loading errors: 1 or 2.
 */
#include "host_common.h"

#define CHECK(call)                                                                                          \
    do {                                                                                                     \
        fmi2Status st_ = (call);                                                                             \
        if (st_ > fmi2Warning) {                                                                             \
            printf("FAILED %s %d\n", #call, (int)st_);                                                       \
            fflush(stdout);                                                                                  \
            fmi2FreeInstance(c);                                                                             \
            printf("freed\n");                                                                               \
            return 0;                                                                                        \
        }                                                                                                    \
    } while (0)

int main(int argc, char **argv)
{
    if (argc < 6) {
        fprintf(stderr, "usage: %s LIBRARY GUID RESOURCE_URI VR_THETA,VR_ALPHA,VR_THETA_REF VR_VM [I:VR=V|R:VR=V ...]\n",
                argv[0]);
        return 1;
    }
    void *lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (!lib) {
        fprintf(stderr, "dlopen: %s\n", dlerror());
        return 2;
    }
    LOAD(fmi2Instantiate) LOAD(fmi2FreeInstance) LOAD(fmi2SetupExperiment) LOAD(fmi2EnterInitializationMode)
    LOAD(fmi2ExitInitializationMode) LOAD(fmi2Terminate) LOAD(fmi2SetReal) LOAD(fmi2SetInteger)
    LOAD(fmi2GetReal) LOAD(fmi2DoStep)

    fmi2ValueReference in[3];
    if (sscanf(argv[4], "%u,%u,%u", &in[0], &in[1], &in[2]) != 3) return 1;
    fmi2ValueReference vr_vm = (fmi2ValueReference)strtoul(argv[5], NULL, 10);

    fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
    fmi2Component c = fmi2Instantiate("ctrl", fmi2CoSimulation, argv[2], argv[3], &cb, fmi2False, fmi2False);
    if (!c) {
        printf("FAILED fmi2Instantiate\n");
        return 0;
    }
    CHECK(fmi2SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0));
    CHECK(fmi2EnterInitializationMode(c));
    for (int i = 6; i < argc; i++) {
        char kind = argv[i][0];
        char *eq = strchr(argv[i], '=');
        if (!eq || argv[i][1] != ':') return 1;
        fmi2ValueReference vr = (fmi2ValueReference)strtoul(argv[i] + 2, NULL, 10);
        if (kind == 'I') {
            fmi2Integer v = (fmi2Integer)strtol(eq + 1, NULL, 10);
            CHECK(fmi2SetInteger(c, &vr, 1, &v));
        } else {
            fmi2Real v = strtod(eq + 1, NULL);
            CHECK(fmi2SetReal(c, &vr, 1, &v));
        }
    }
    CHECK(fmi2ExitInitializationMode(c));
    const double h = 0.002;
    double u[3], vm;
    long k = 0;
    while (scanf("%lf %lf %lf", &u[0], &u[1], &u[2]) == 3) {
        CHECK(fmi2SetReal(c, in, 3, u));
        CHECK(fmi2DoStep(c, k * h, h, fmi2True));
        CHECK(fmi2GetReal(c, &vr_vm, 1, &vm));
        k++;
        printf("%.17g\n", vm);
    }
    CHECK(fmi2Terminate(c));
    fmi2FreeInstance(c);
    printf("freed\n");
    return 0;
}
