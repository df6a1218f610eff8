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

/* declare and load one fmi2 function from `lib`, or exit 2 */
#define LOAD(name)                                                                                           \
    name##TYPE *name = (name##TYPE *)host_sym(lib, #name);                                                   \
    if (!name) {                                                                                             \
        fprintf(stderr, "missing symbol %s\n", #name);                                                       \
        return 2;                                                                                            \
    }

#endif
