/* What the test hosts share: the FMI logger (prints to stderr) and library loading, on POSIX
 * (dlopen) and on Windows (LoadLibrary; MinGW-w64's own printf/scanf, exact like glibc's). */
#ifndef HOST_COMMON_H
#define HOST_COMMON_H

#ifdef _WIN32
#define __USE_MINGW_ANSI_STDIO 1
#endif
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#ifdef _WIN32
#include <windows.h>
typedef HMODULE host_lib;
#define host_open(path) LoadLibraryA(path)
#define host_sym(lib, name) ((void *)GetProcAddress(lib, name))
static const char *host_error(void)
{
    static char msg[32];
    snprintf(msg, sizeof msg, "Windows error %lu", (unsigned long)GetLastError());
    return msg;
}
#else
#include <dlfcn.h>
typedef void *host_lib;
#define host_open(path) dlopen(path, RTLD_NOW | RTLD_LOCAL)
#define host_sym(lib, name) dlsym(lib, name)
#define host_error() dlerror()
#endif

#include "fmi2Functions.h"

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

/* One FMU's library and the fmi2 functions the hosts call (loop_host, state_fuzz): load_fmu fills it. */
typedef struct {
    host_lib lib;
    fmi2Component c;
    fmi2InstantiateTYPE *instantiate;
    fmi2SetupExperimentTYPE *setup;
    fmi2EnterInitializationModeTYPE *enter;
    fmi2ExitInitializationModeTYPE *exit_init;
    fmi2SetRealTYPE *set_real;
    fmi2SetIntegerTYPE *set_int;
    fmi2GetRealTYPE *get_real;
    fmi2GetIntegerTYPE *get_int;
    fmi2DoStepTYPE *do_step;
    fmi2TerminateTYPE *terminate;
    fmi2FreeInstanceTYPE *free_instance;
    fmi2GetFMUstateTYPE *get_state;
    fmi2SetFMUstateTYPE *set_state;
    fmi2FreeFMUstateTYPE *free_state;
    fmi2SerializedFMUstateSizeTYPE *ser_size;
    fmi2SerializeFMUstateTYPE *serialize;
    fmi2DeSerializeFMUstateTYPE *deserialize;
} Fmu;

/* Load the library at `path` and every function of Fmu (FMI 2.0 has every FMU export them all): 0, or -1
 * with the cause on stderr. */
static inline int load_fmu(Fmu *f, const char *path)
{
    memset(f, 0, sizeof *f);
    f->lib = host_open(path);
    if (!f->lib) {
        fprintf(stderr, "cannot load %s: %s\n", path, host_error());
        return -1;
    }
#define SYM(field, name)                                                                                     \
    if (!(f->field = (name##TYPE *)host_sym(f->lib, #name))) {                                               \
        fprintf(stderr, "missing %s in %s\n", #name, path);                                                  \
        return -1;                                                                                           \
    }
    SYM(instantiate, fmi2Instantiate) SYM(setup, fmi2SetupExperiment) SYM(enter, fmi2EnterInitializationMode)
    SYM(exit_init, fmi2ExitInitializationMode) SYM(set_real, fmi2SetReal) SYM(set_int, fmi2SetInteger)
    SYM(get_real, fmi2GetReal) SYM(get_int, fmi2GetInteger) SYM(do_step, fmi2DoStep)
    SYM(terminate, fmi2Terminate) SYM(free_instance, fmi2FreeInstance) SYM(get_state, fmi2GetFMUstate)
    SYM(set_state, fmi2SetFMUstate) SYM(free_state, fmi2FreeFMUstate) SYM(ser_size, fmi2SerializedFMUstateSize)
    SYM(serialize, fmi2SerializeFMUstate) SYM(deserialize, fmi2DeSerializeFMUstate)
#undef SYM
    return 0;
}

/* declare and load one fmi2 function from `lib`, or exit 2 */
#define LOAD(name)                                                                                           \
    name##TYPE *name = (name##TYPE *)host_sym(lib, #name);                                                   \
    if (!name) {                                                                                             \
        fprintf(stderr, "missing symbol %s\n", #name);                                                       \
        return 2;                                                                                            \
    }

#endif
