/* Minimal FMI 2.0 co-simulation host for RotaryPendulum.fmu: no Python in this process.
 *
 * usage: host LIBRARY GUID VR_VM VR_OUT[,VR_OUT...] [VR=VALUE ...] < inputs
 *   Instantiates the FMU from the shared LIBRARY, sets the listed Real parameters in
 *   initialization mode, then for each line of stdin (a voltage) sets Vm, calls fmi2DoStep
 *   at 2 ms, and prints "time out1 out2 ..." with %.17g.  Exit status 0 on success.
 */
#include "host_common.h"

/* on failure: report, free the instance (it must stay freeable after any error), exit 3 */
#define CHECK(call)                                                                                          \
    if ((call) > fmi2Warning) {                                                                              \
        fprintf(stderr, "%s failed\n", #call);                                                               \
        fmi2FreeInstance(c);                                                                                 \
        dlclose(lib);                                                                                        \
        return 3;                                                                                            \
    }

int main(int argc, char **argv)
{
    if (argc < 5) {
        fprintf(stderr, "usage: %s LIBRARY GUID VR_VM VR_OUT[,VR_OUT...] [VR=VALUE ...] < inputs\n", argv[0]);
        return 1;
    }
    void *lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (!lib) {
        fprintf(stderr, "dlopen: %s\n", dlerror());
        return 2;
    }
    LOAD(fmi2Instantiate) LOAD(fmi2FreeInstance) LOAD(fmi2SetupExperiment) LOAD(fmi2EnterInitializationMode)
    LOAD(fmi2ExitInitializationMode) LOAD(fmi2Terminate) LOAD(fmi2SetReal) LOAD(fmi2GetReal) LOAD(fmi2DoStep)

    fmi2ValueReference vr_vm = (fmi2ValueReference)strtoul(argv[3], NULL, 10);
    fmi2ValueReference outs[64];
    size_t nout = 0;
    for (char *tok = strtok(argv[4], ","); tok && nout < 64; tok = strtok(NULL, ","))
        outs[nout++] = (fmi2ValueReference)strtoul(tok, NULL, 10);

    fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
    const char *resources = getenv("FMU_RESOURCES"); /* the FMU's resources folder, a file: URI */
    fmi2Component c = fmi2Instantiate("host", fmi2CoSimulation, argv[2], resources ? resources : "file:///tmp", &cb,
                                      fmi2False, fmi2False);
    if (!c) return 3;
    CHECK(fmi2SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0));
    CHECK(fmi2EnterInitializationMode(c));
    for (int i = 5; i < argc; i++) {
        char *eq = strchr(argv[i], '=');
        if (!eq) return 1;
        fmi2ValueReference vr = (fmi2ValueReference)strtoul(argv[i], NULL, 10);
        fmi2Real v = strtod(eq + 1, NULL);
        CHECK(fmi2SetReal(c, &vr, 1, &v));
    }
    CHECK(fmi2ExitInitializationMode(c));
    const double h = 0.002;
    double vm, y[64];
    long k = 0;
    while (scanf("%lf", &vm) == 1) {
        double t = k * h;
        CHECK(fmi2SetReal(c, &vr_vm, 1, &vm));
        CHECK(fmi2DoStep(c, t, h, fmi2True));
        CHECK(fmi2GetReal(c, outs, nout, y));
        k++;
        printf("%.17g", k * h);
        for (size_t i = 0; i < nout; i++) printf(" %.17g", y[i]);
        printf("\n");
    }
    CHECK(fmi2Terminate(c));
    fmi2FreeInstance(c);
    dlclose(lib);
    return 0;
}
