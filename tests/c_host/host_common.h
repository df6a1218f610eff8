/* What the two test hosts share: the FMI logger (prints to stderr) and symbol loading. */
#ifndef HOST_COMMON_H
#define HOST_COMMON_H

#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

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
    name##TYPE *name = (name##TYPE *)dlsym(lib, #name);                                                      \
    if (!name) {                                                                                             \
        fprintf(stderr, "missing symbol %s\n", #name);                                                       \
        return 2;                                                                                            \
    }

#endif
