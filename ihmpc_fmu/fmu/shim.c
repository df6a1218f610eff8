/* IHMPCControllerPy.fmu, binaries/linux64/IHMPCControllerPy.so: a forwarding shim in front of
 * pythonfmu's binary (IHMPCControllerPy_pythonfmu.so, next to this library).
 *
 * Why: pythonfmu turns every Python exception into fmi2Fatal, and its exception handler
 * (handle_py_exception) already releases the slave's Python objects without clearing the
 * pointers.  Any later call on that instance, fmi2FreeInstance included, uses freed Python
 * objects: fmpy segfaults in fmi2FreeInstance after a fatal in fmi2ExitInitializationMode, and
 * after a fatal in fmi2DoStep the forwarded free corrupts the heap (a later garbage collection
 * crashes).  And pythonfmu's binary is not linked to libpython, so a C/C++ host needs
 * LD_PRELOAD, PYTHONHOME and PYTHONPATH.
 *
 * What the shim does:
 * - exports every FMI 2.0 function and forwards it to the inner library, which it dlopens from
 *   its own folder (found with dladdr) at the first fmi2Instantiate and keeps loaded;
 * - checks what pythonfmu does not before forwarding: fmuType, GUID (compiled in from
 *   resources/shim_guid.txt, so one binary compiled at install serves every build), that fmuResourceLocation is a file: URI of a folder holding the slave (pythonfmu
 *   segfaults otherwise), finite doStep arguments, valid UTF-8 in fmi2SetString;
 * - maps an inner fmi2Fatal to fmi2Error, logs "IHMPCControllerPy: Python error in <function>;
 *   instance unusable until fmi2Reset or fmi2SetFMUstate" (category logStatusError) and poisons
 *   the instance: every later call returns fmi2Error without reaching Python, except fmi2Reset
 *   and fmi2SetFMUstate, which recover (FMI 2.0 section 2.1.3), and the other FMU state functions
 *   (allowed in the error state), which run on a new inner instance made for that.  The failed
 *   inner instance is never called again, not even freed (its Python objects are already released;
 *   the C++ object left behind is a few hundred bytes);
 * - a state the slave refuses (fmi2SetFMUstate, fmi2DeSerializeFMUstate) is fmi2Error with the slave's
 *   reason logged, and the instance goes on from its own state: the slave logs the refusal instead of
 *   raising (an exception ends a pythonfmu instance), and the shim returns fmi2Error for a
 *   fmi2SetFMUstate that logged an error and for a deserialized refusal marker (freed, NULL);
 * - passes the inner instance's log messages to the host: Python errors reach the host even with
 *   debug logging off (pythonfmu drops every message then), '%' in a Python message is no longer
 *   read as a format directive, and pythonfmu's fmi2Fatal messages are logged as fmi2Error, except
 *   its "Fatal py exception encountered ... unknown error" after a message of the slave's own;
 * - when the process has no Python (a C or C++ host), loads the build machine's libpython
 *   (RTLD_GLOBAL), sets PYTHONHOME / PYTHONPATH from resources/python_runtime.txt, each only if
 *   the user has not set it, and starts the interpreter (never finalized: see prepare_python).
 *   A process that already runs Python (fmpy, libcosimpy) is left alone;
 * - releases pythonfmu's interpreter guard from an exit handler that runs before the inner
 *   library's static destructors (see release_python_state).
 *
 * Build (CMakeLists.txt does, at install): cc -O2 -fPIC -shared -pthread -I<FMI 2.0 headers>
 *        -o IHMPCControllerPy.so shim.c -ldl
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <elf.h>
#include <limits.h>
#include <math.h>
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>
#include <sys/stat.h>

#include "fmi2Functions.h"
#define SHIM_GUID_FILE "shim_guid.txt" /* in resources/: the GUID of the FMU this shim serves (one binary, any build) */

#ifndef SHIM_INNER_LIBRARY
#define SHIM_INNER_LIBRARY "IHMPCControllerPy_pythonfmu.so"
#endif
#define SHIM_RUNTIME_FILE "python_runtime.txt"
#define SHIM_MAGIC 0x1c0a7e11u
#define SHIM_MSG 4096

#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC diagnostic ignored "-Wformat-truncation" /* long paths are cut, on purpose */
#endif

/* ------------------------------------------------------------------ the inner library */
#define SHIM_FUNCTIONS(X)                                                                                    \
    X(fmi2SetDebugLogging) X(fmi2Instantiate) X(fmi2FreeInstance) X(fmi2SetupExperiment)                    \
    X(fmi2EnterInitializationMode) X(fmi2ExitInitializationMode) X(fmi2Terminate) X(fmi2Reset)             \
    X(fmi2GetReal) X(fmi2GetInteger) X(fmi2GetBoolean) X(fmi2GetString) X(fmi2SetReal) X(fmi2SetInteger)    \
    X(fmi2SetBoolean) X(fmi2SetString) X(fmi2GetFMUstate) X(fmi2SetFMUstate) X(fmi2FreeFMUstate)           \
    X(fmi2SerializedFMUstateSize) X(fmi2SerializeFMUstate) X(fmi2DeSerializeFMUstate)                      \
    X(fmi2GetDirectionalDerivative) X(fmi2EnterEventMode) X(fmi2NewDiscreteStates)                         \
    X(fmi2EnterContinuousTimeMode) X(fmi2CompletedIntegratorStep) X(fmi2SetTime) X(fmi2SetContinuousStates) \
    X(fmi2GetDerivatives) X(fmi2GetEventIndicators) X(fmi2GetContinuousStates)                             \
    X(fmi2GetNominalsOfContinuousStates) X(fmi2SetRealInputDerivatives) X(fmi2GetRealOutputDerivatives)    \
    X(fmi2DoStep) X(fmi2CancelStep) X(fmi2GetStatus) X(fmi2GetRealStatus) X(fmi2GetIntegerStatus)           \
    X(fmi2GetBooleanStatus) X(fmi2GetStringStatus)

#define SHIM_FIELD(name) name##TYPE *name;
static struct {
    SHIM_FUNCTIONS(SHIM_FIELD)
} inner;
#undef SHIM_FIELD

static void *inner_lib; /* never closed: Python cannot be unloaded, and instances share it */
static pthread_mutex_t load_lock = PTHREAD_MUTEX_INITIALIZER;

/* ------------------------------------------------------------------ the wrapper */
typedef struct {
    unsigned magic;
    fmi2Component inner;
    fmi2CallbackLogger logger; /* the host's */
    fmi2ComponentEnvironment env;
    fmi2CallbackFreeMemory free_memory;
    fmi2CallbackFunctions to_inner; /* the inner instance logs through shim_logger */
    fmi2Boolean logging_on;         /* the host's debug logging */
    const char *poisoned;           /* NULL, or the function whose Python error made the instance unusable */
    int inner_failed;               /* the inner instance had a Python error: never call it again */
    unsigned long errors_logged;    /* errors the inner instance logged: a state call that logged one failed */
    int error_logged;               /* the slave logged an error in the current call (see shim_logger) */
    fmi2Boolean visible;
    char location[PATH_MAX + 8];    /* file://<resources folder>, as given to the inner instance */
    char guid[128];                 /* the FMU's GUID (resources/shim_guid.txt) */
    char name[];                    /* the instance name, for the logger */
} Shim;

/* Log a literal message through the host's logger, which reads it as a format string: escape '%'. */
static void host_log(fmi2CallbackLogger logger, fmi2ComponentEnvironment env, const char *name, fmi2Status status,
                     const char *category, const char *message)
{
    char buf[2 * SHIM_MSG];
    size_t j = 0;
    for (const char *p = message; *p && j + 2 < sizeof buf; p++) {
        if (*p == '%') buf[j++] = '%';
        buf[j++] = *p;
    }
    buf[j] = '\0';
    if (logger)
        logger(env, name ? name : "", status, category, buf);
    else
        fprintf(stderr, "[%s] %s: %s\n", category, name ? name : "", message);
}

static void shim_log(fmi2CallbackLogger logger, fmi2ComponentEnvironment env, const char *name, fmi2Status status,
                     const char *message)
{
    host_log(logger, env, name, status, "logStatusError", message);
}

/* how pythonfmu's handle_py_exception begins the message of an exception it turns into fmi2Fatal */
#define PYTHONFMU_FATAL "Fatal py exception encountered"

/* The inner instance's logger.  The inner instance always has debug logging on, so that its errors
 * reach the host even when the host turned logging off; the shim filters instead: with the host's
 * logging off only warnings and errors pass.  pythonfmu passes its (Python) message as the format
 * string, without arguments: it is taken literally.  Its fmi2Fatal messages are logged as
 * fmi2Error, as the shim returns fmi2Error for them. */
static void shim_logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status, fmi2String category,
                        fmi2String message, ...)
{
    Shim *s = (Shim *)env;
    if (!s || s->magic != SHIM_MAGIC || !message) return;
    if (strncmp(message, PYTHONFMU_FATAL, sizeof PYTHONFMU_FATAL - 1) == 0) {
        /* pythonfmu's wrapper of the exception the slave raised after logging its own message: it adds
           nothing but "unknown error" then, so it is left out; without a message of the slave's it is
           the only word of the failure and passes */
        if (s->error_logged) return;
    } else if (status >= fmi2Error) {
        s->error_logged = 1;
    }
    if (status == fmi2Fatal) status = fmi2Error;
    if (status >= fmi2Error) s->errors_logged++;
    if (!s->logging_on && status < fmi2Warning) return;
    if (!category || !*category) category = status >= fmi2Error ? "logStatusError" : "logAll";
    host_log(s->logger, s->env, name ? name : s->name, status, category, message);
}

static void poison(Shim *s, const char *function)
{
    char msg[SHIM_MSG];
    s->poisoned = function;
    s->inner_failed = 1;
    snprintf(msg, sizeof msg,
             "IHMPCControllerPy: Python error in %s; instance unusable until fmi2Reset or fmi2SetFMUstate", function);
    shim_log(s->logger, s->env, s->name, fmi2Error, msg);
}

/* 1 (and logged when possible) if the call must not reach the inner instance. */
static int refuse(Shim *s, const char *function)
{
    char msg[SHIM_MSG];
    if (!s || s->magic != SHIM_MAGIC) return 1;
    if (s->poisoned) {
        snprintf(msg, sizeof msg,
                 "IHMPCControllerPy: %s refused: the instance is unusable after a Python error in %s; call "
                 "fmi2Reset or fmi2SetFMUstate, or free it",
                 function, s->poisoned);
        shim_log(s->logger, s->env, s->name, fmi2Error, msg);
        return 1;
    }
    return 0;
}

static fmi2Status missing(Shim *s, const char *function)
{
    char msg[SHIM_MSG];
    snprintf(msg, sizeof msg, "IHMPCControllerPy: %s is not supported (co-simulation FMU)", function);
    shim_log(s->logger, s->env, s->name, fmi2Error, msg);
    return fmi2Error;
}

static fmi2Status checked(Shim *s, const char *function, fmi2Status status)
{
    s->error_logged = 0; /* the call is over */
    if (status == fmi2Fatal) {
        poison(s, function);
        return fmi2Error;
    }
    return status;
}

#define FORWARD(fn, c, ...)                                                                                  \
    do {                                                                                                     \
        Shim *s_ = (Shim *)(c);                                                                              \
        if (refuse(s_, #fn)) return fmi2Error;                                                               \
        if (!inner.fn) return missing(s_, #fn);                                                              \
        return checked(s_, #fn, inner.fn(s_->inner, __VA_ARGS__));                                           \
    } while (0)

#define FORWARD0(fn, c)                                                                                      \
    do {                                                                                                     \
        Shim *s_ = (Shim *)(c);                                                                              \
        if (refuse(s_, #fn)) return fmi2Error;                                                               \
        if (!inner.fn) return missing(s_, #fn);                                                              \
        return checked(s_, #fn, inner.fn(s_->inner));                                                       \
    } while (0)

/* ------------------------------------------------------------------ loading */
static void dirname_of(const char *path, char *out, size_t n)
{
    snprintf(out, n, "%s", path);
    char *slash = strrchr(out, '/');
    if (slash)
        *slash = '\0';
    else
        snprintf(out, n, ".");
}

static int hexval(char ch)
{
    if (ch >= '0' && ch <= '9') return ch - '0';
    if (ch >= 'a' && ch <= 'f') return ch - 'a' + 10;
    if (ch >= 'A' && ch <= 'F') return ch - 'A' + 10;
    return -1;
}

/* file:///a/b%20c/ , file://localhost/a , file:/a  ->  /a/b c ; 0 on success */
static int uri_to_path(const char *uri, char *out, size_t n)
{
    const char *p = uri;
    if (!p || !*p) return -1;
    if (strncasecmp(p, "file:", 5) == 0) {
        p += 5;
        if (p[0] == '/' && p[1] == '/') {
            p += 2;
            if (*p != '/') { /* an authority ("localhost"): skip it */
                p = strchr(p, '/');
                if (!p) return -1;
            }
        }
    }
    size_t j = 0;
    for (; *p && j + 1 < n; p++) {
        int hi, lo;
        if (p[0] == '%' && (hi = hexval(p[1])) >= 0 && (lo = hexval(p[2])) >= 0) {
            out[j++] = (char)(hi * 16 + lo);
            p += 2;
        } else {
            out[j++] = *p;
        }
    }
    out[j] = '\0';
    while (j > 1 && out[j - 1] == '/') out[--j] = '\0';
    return j ? 0 : -1;
}

static int is_file(const char *path, int dir)
{
    struct stat st;
    return stat(path, &st) == 0 && (dir ? S_ISDIR(st.st_mode) : S_ISREG(st.st_mode));
}

typedef struct {
    char libpython[PATH_MAX];
    char home[PATH_MAX];
    char path[8 * PATH_MAX];
} Runtime;

static int read_runtime(const char *file, Runtime *rt)
{
    char line[8 * PATH_MAX + 32];
    FILE *f = fopen(file, "r");
    if (!f) return -1;
    while (fgets(line, sizeof line, f)) {
        line[strcspn(line, "\r\n")] = '\0';
        char *eq = strchr(line, '=');
        if (!eq) continue;
        *eq = '\0';
        const char *v = eq + 1;
        if (strcmp(line, "libpython") == 0) snprintf(rt->libpython, sizeof rt->libpython, "%s", v);
        else if (strcmp(line, "home") == 0) snprintf(rt->home, sizeof rt->home, "%s", v);
        else if (strcmp(line, "path") == 0) snprintf(rt->path, sizeof rt->path, "%s", v);
    }
    fclose(f);
    return 0;
}

/* No Python in the process (or one not yet started): make the build machine's Python available.
 * Writes what it did (or could not do) into note. */
static void prepare_python(const char *resources, char *note, size_t n)
{
    typedef int py_is_initialized_t(void);
    py_is_initialized_t *initialized = (py_is_initialized_t *)dlsym(RTLD_DEFAULT, "Py_IsInitialized");
    if (initialized && initialized()) return; /* a Python host (fmpy, libcosimpy): change nothing */

    char file[PATH_MAX + 64];
    Runtime rt = {{0}, {0}, {0}};
    snprintf(file, sizeof file, "%s/%s", resources, SHIM_RUNTIME_FILE);
    if (read_runtime(file, &rt) != 0) {
        snprintf(note, n, "; %s not readable", file);
        return;
    }
    if (!initialized) {
        if (!rt.libpython[0]) {
            snprintf(note, n, "; the build's Python is static (no libpython): LD_PRELOAD a libpython");
        } else if (!dlopen(rt.libpython, RTLD_NOW | RTLD_GLOBAL)) {
            /* another machine: the same soname on the library search path */
            const char *base = strrchr(rt.libpython, '/');
            base = base ? base + 1 : rt.libpython;
            if (!dlopen(base, RTLD_NOW | RTLD_GLOBAL))
                snprintf(note, n, "; cannot load the Python runtime %s (%s): LD_PRELOAD a libpython of the same "
                         "version", rt.libpython, base);
        }
    }
    /* the user's settings win; a home that does not exist here would abort Py_Initialize */
    if (!getenv("PYTHONHOME") && rt.home[0] && is_file(rt.home, 1)) setenv("PYTHONHOME", rt.home, 0);
    if (!getenv("PYTHONPATH") && rt.path[0]) setenv("PYTHONPATH", rt.path, 0);

    /* Start Python here rather than leave it to pythonfmu: pythonfmu finalizes the interpreter it
     * started from a static destructor at process exit, after the C++ extension modules (scipy's)
     * have run their own static destructors, and that crashes about one C-host run in five.  An
     * interpreter pythonfmu finds running is never finalized by it.  The GIL is released for
     * pythonfmu's PyGILState_Ensure. */
    typedef void py_initialize_ex_t(int);
    typedef void *py_eval_save_thread_t(void);
    initialized = (py_is_initialized_t *)dlsym(RTLD_DEFAULT, "Py_IsInitialized");
    py_initialize_ex_t *init = (py_initialize_ex_t *)dlsym(RTLD_DEFAULT, "Py_InitializeEx");
    py_eval_save_thread_t *save = (py_eval_save_thread_t *)dlsym(RTLD_DEFAULT, "PyEval_SaveThread");
    if (initialized && init && save && !initialized()) {
        init(0); /* 0: leave the host's signal handlers alone */
        save();
    }
}

/* pythonfmu 0.7 keeps its interpreter guard in a global std::shared_ptr<PyState> whose static
 * destructor is registered (__cxa_atexit) when the library is loaded, and it resets the same
 * pointer again from its ELF destructor (finalizePythonInterpreter, .fini_array).  At process
 * exit glibc runs the atexit list first and _dl_fini afterwards, so the second reset reads the
 * freed control block (valgrind: invalid read in finalizePythonInterpreter; heap corruption,
 * "corrupted double-linked list", exit 134, in 15 of 100 runs of an fmpy script).  This handler is registered
 * after the inner library is loaded, so it runs before that static destructor: it releases the
 * guard once, and both later resets find a null pointer.  In a process whose Python was started
 * by the host or by prepare_python, the guard does not finalize Python; it only joins its thread. */
static void (*inner_release)(void);

static void release_python_state(void)
{
    if (inner_release) inner_release();
}

/* The folder of this library (binaries/linux64); 0 on success. */
static int own_folder(char *out, size_t n)
{
    Dl_info info;
    if (!dladdr((void *)&fmi2Instantiate, &info) || !info.dli_fname) return -1;
    dirname_of(info.dli_fname, out, n);
    return 0;
}

/* 0 if the ELF file lib is complete: dlopen maps each PT_LOAD segment, and one that reaches past the end
 * of a truncated file faults (SIGBUS) at its first access.  Else -1 and a message in err. */
static int elf_complete(const char *lib, char *err, size_t n)
{
    struct stat st;
    Elf64_Ehdr eh;
    FILE *f = fopen(lib, "rb");
    if (!f || fstat(fileno(f), &st) != 0) {
        if (f) fclose(f);
        return 0; /* dlopen reports it */
    }
    int ok = fread(&eh, sizeof eh, 1, f) == 1 && eh.e_ident[EI_CLASS] == ELFCLASS64 &&
             eh.e_phoff + (unsigned long long)eh.e_phnum * eh.e_phentsize <= (unsigned long long)st.st_size &&
             eh.e_phentsize == sizeof(Elf64_Phdr);
    for (unsigned i = 0; ok && i < eh.e_phnum; i++) {
        Elf64_Phdr ph;
        ok = fseek(f, (long)(eh.e_phoff + i * sizeof ph), SEEK_SET) == 0 && fread(&ph, sizeof ph, 1, f) == 1 &&
             (ph.p_type != PT_LOAD || ph.p_offset + ph.p_filesz <= (unsigned long long)st.st_size);
    }
    fclose(f);
    if (!ok)
        snprintf(err, n, "IHMPCControllerPy: cannot load %s: the file is truncated or damaged (%lld bytes; its ELF "
                 "headers and loadable segments do not fit)", lib, (long long)st.st_size);
    return ok ? 0 : -1;
}

/* 0 when the inner library is loaded; else a message in err.  resources: the FMU's resources folder. */
static int load_inner(const char *resources, char *err, size_t n)
{
    int rc = 0;
    pthread_mutex_lock(&load_lock);
    if (inner_lib) goto done;

    char here[PATH_MAX], lib[PATH_MAX + 64], note[2 * PATH_MAX] = "";
    if (own_folder(here, sizeof here) != 0) {
        snprintf(err, n, "IHMPCControllerPy: cannot find the folder of the FMU's shim library");
        rc = -1;
        goto done;
    }
    prepare_python(resources, note, sizeof note);

    snprintf(lib, sizeof lib, "%s/%s", here, SHIM_INNER_LIBRARY);
    if (elf_complete(lib, err, n) != 0) {
        rc = -1;
        goto done;
    }
    void *h = dlopen(lib, RTLD_NOW | RTLD_LOCAL);
    if (!h) {
        const char *e = dlerror();
        snprintf(err, n, "IHMPCControllerPy: cannot load %s: %s%s", lib, e ? e : "unknown error", note);
        rc = -1;
        goto done;
    }
#define SHIM_LOAD(name) inner.name = (name##TYPE *)dlsym(h, #name);
    SHIM_FUNCTIONS(SHIM_LOAD)
#undef SHIM_LOAD
    if (!inner.fmi2Instantiate || !inner.fmi2FreeInstance) {
        snprintf(err, n, "IHMPCControllerPy: %s exports no fmi2Instantiate/fmi2FreeInstance", lib);
        rc = -1;
        goto done;
    }
    inner_release = (void (*)(void))dlsym(h, "finalizePythonInterpreter");
    if (inner_release) atexit(release_python_state);
    inner_lib = h;
done:
    pthread_mutex_unlock(&load_lock);
    return rc;
}

/* The resources folder from fmuResourceLocation (NULL or "": the FMU's own resources next to this
 * library), checked to hold the slave pythonfmu will import; 0 on success, else a message in err. */
static int resolve_resources(const char *uri, char *out, size_t n, char *err, size_t en)
{
    char path[PATH_MAX], file[PATH_MAX + 64], module[256] = "";
    if (!uri || !*uri) {
        char here[PATH_MAX];
        if (own_folder(here, sizeof here) != 0) {
            snprintf(err, en, "IHMPCControllerPy: fmuResourceLocation is empty and the FMU's folder is unknown");
            return -1;
        }
        snprintf(file, sizeof file, "%s/../../resources", here); /* binaries/linux64/ -> resources/ */
        if (!realpath(file, path)) snprintf(path, sizeof path, "%s", file);
    } else if (strncasecmp(uri, "file:", 5) != 0 || uri_to_path(uri, path, sizeof path) != 0 ||
               path[0] != '/') {
        snprintf(err, en, "IHMPCControllerPy: fmuResourceLocation '%s' is not a file: URI of the FMU's resources "
                 "folder (e.g. file:///path/to/unzipped/resources)", uri);
        return -1;
    }
    if (!is_file(path, 1)) {
        snprintf(err, en, "IHMPCControllerPy: fmuResourceLocation '%s': folder %s does not exist", uri ? uri : "",
                 path);
        return -1;
    }
    snprintf(file, sizeof file, "%s/slavemodule.txt", path);
    FILE *f = fopen(file, "r");
    if (f) {
        if (!fgets(module, sizeof module, f)) module[0] = '\0';
        fclose(f);
        module[strcspn(module, "\r\n")] = '\0';
        snprintf(file, sizeof file, "%s/%s.py", path, module);
    }
    if (!f || !module[0] || !is_file(file, 0)) {
        snprintf(file, sizeof file, "%s/resources/slavemodule.txt", path);
        if (is_file(file, 0))
            snprintf(err, en, "IHMPCControllerPy: fmuResourceLocation '%s' is the FMU's unzip folder, not its "
                     "resources folder: pass %s/resources", uri ? uri : "", path);
        else
            snprintf(err, en, "IHMPCControllerPy: fmuResourceLocation '%s': %s holds no controller slave "
                     "(slavemodule.txt and the module it names)", uri ? uri : "", path);
        return -1;
    }
    snprintf(out, n, "%s", path);
    return 0;
}

/* The FMU's GUID from <resources>/shim_guid.txt (its first line); 0 on success, else a message in err. */
static int read_guid(const char *resources, char *out, size_t n, char *err, size_t en)
{
    char file[PATH_MAX + 64];
    snprintf(file, sizeof file, "%s/" SHIM_GUID_FILE, resources);
    FILE *f = fopen(file, "r");
    int ok = f && fgets(out, (int)n, f) != NULL;
    if (f) fclose(f);
    if (ok) out[strcspn(out, "\r\n")] = '\0';
    if (!ok || !out[0]) {
        snprintf(err, en, "IHMPCControllerPy: fmi2Instantiate: cannot read the FMU's GUID from %s", file);
        return -1;
    }
    return 0;
}

/* ------------------------------------------------------------------ FMI 2.0: common functions */
const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }

const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[])
{
    /* the inner instance keeps logging (all categories when the host turns logging off): see shim_logger */
    Shim *s = (Shim *)c;
    if (refuse(s, "fmi2SetDebugLogging")) return fmi2Error;
    s->logging_on = loggingOn;
    if (!inner.fmi2SetDebugLogging) return missing(s, "fmi2SetDebugLogging");
    return checked(s, "fmi2SetDebugLogging",
                   inner.fmi2SetDebugLogging(s->inner, fmi2True, loggingOn ? nCategories : 0,
                                             loggingOn ? categories : NULL));
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn)
{
    char err[SHIM_MSG], resources[PATH_MAX];
    fmi2CallbackLogger logger = functions ? functions->logger : NULL;
    fmi2ComponentEnvironment env = functions ? functions->componentEnvironment : NULL;
    if (fmuType != fmi2CoSimulation) {
        snprintf(err, sizeof err, "IHMPCControllerPy: fmi2Instantiate: fmuType %d refused: this FMU supports "
                 "co-simulation only", (int)fmuType);
        shim_log(logger, env, instanceName, fmi2Error, err);
        return NULL;
    }
    char guid[128] = "";
    if (resolve_resources(fmuResourceLocation, resources, sizeof resources, err, sizeof err) != 0 ||
        read_guid(resources, guid, sizeof guid, err, sizeof err) != 0) {
        shim_log(logger, env, instanceName, fmi2Error, err);
        return NULL;
    }
    if (!fmuGUID || strcmp(fmuGUID, guid) != 0) {
        snprintf(err, sizeof err, "IHMPCControllerPy: fmi2Instantiate: GUID '%s' does not match this FMU's '%s' "
                 "(resources/" SHIM_GUID_FILE ")", fmuGUID ? fmuGUID : "(null)", guid);
        shim_log(logger, env, instanceName, fmi2Error, err);
        return NULL;
    }
    if (load_inner(resources, err, sizeof err) != 0) {
        shim_log(logger, env, instanceName, fmi2Error, err);
        return NULL;
    }
    const char *name = instanceName ? instanceName : "";
    size_t size = sizeof(Shim) + strlen(name) + 1;
    int host_memory = functions && functions->allocateMemory && functions->freeMemory;
    Shim *s = host_memory ? functions->allocateMemory(1, size) : calloc(1, size);
    if (!s) {
        shim_log(logger, env, name, fmi2Error, "IHMPCControllerPy: out of memory");
        return NULL;
    }
    memset(s, 0, size);
    s->magic = SHIM_MAGIC;
    s->logger = logger;
    s->env = env;
    s->free_memory = host_memory ? functions->freeMemory : free;
    memcpy(s->name, name, strlen(name) + 1);
    snprintf(s->guid, sizeof s->guid, "%s", guid);
    s->logging_on = loggingOn;
    s->visible = visible;
    s->to_inner.logger = shim_logger;
    s->to_inner.allocateMemory = functions ? functions->allocateMemory : NULL;
    s->to_inner.freeMemory = functions ? functions->freeMemory : NULL;
    s->to_inner.stepFinished = NULL; /* asynchronous doStep is not offered */
    s->to_inner.componentEnvironment = s;
    /* pythonfmu strips "file://" and does not decode the rest: give it the decoded path */
    snprintf(s->location, sizeof s->location, "file://%s", resources);
    s->inner = inner.fmi2Instantiate(instanceName, fmuType, fmuGUID, s->location, &s->to_inner, visible, fmi2True);
    if (!s->inner) {
        shim_log(logger, env, name, fmi2Error,
                 "IHMPCControllerPy: fmi2Instantiate failed in Python (see the messages above)");
        s->magic = 0;
        s->free_memory(s);
        return NULL;
    }
    return s;
}

/* After a Python error: a new inner instance in place of the failed one (which is left alone, see
 * fmi2FreeInstance); the instance stays in the error state until fmi2Reset or fmi2SetFMUstate.
 * 0 on success. */
static int renew_inner(Shim *s, const char *function)
{
    char msg[SHIM_MSG];
    if (!s->inner_failed) return 0;
    fmi2Component fresh = inner.fmi2Instantiate(s->name, fmi2CoSimulation, s->guid, s->location, &s->to_inner,
                                                s->visible, fmi2True);
    if (!fresh) {
        snprintf(msg, sizeof msg, "IHMPCControllerPy: %s: a new Python instance could not be made (see the messages "
                 "above); the instance stays unusable after the Python error in %s", function, s->poisoned);
        shim_log(s->logger, s->env, s->name, fmi2Error, msg);
        return -1;
    }
    s->inner = fresh;
    s->inner_failed = 0;
    return 0;
}

/* The FMU state functions, allowed in the error state: 1 (and logged) if the call must not reach the inner
 * instance. */
static int refuse_state_call(Shim *s, const char *function)
{
    if (!s || s->magic != SHIM_MAGIC) return 1;
    return renew_inner(s, function) != 0;
}

void fmi2FreeInstance(fmi2Component c)
{
    Shim *s = (Shim *)c;
    if (!s || s->magic != SHIM_MAGIC) return;
    /* After a Python error the inner instance's Python objects are already released: freeing it
     * would release them again (fmpy: segfault after exitInitializationMode; heap corruption after
     * doStep).  Leak the inner C++ object instead. */
    if (!s->inner_failed) inner.fmi2FreeInstance(s->inner);
    s->magic = 0;
    s->free_memory(s);
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime)
{
    Shim *s = (Shim *)c;
    char msg[SHIM_MSG];
    if (refuse(s, "fmi2SetupExperiment")) return fmi2Error;
    if (!isfinite(startTime)) {
        snprintf(msg, sizeof msg, "IHMPCControllerPy: fmi2SetupExperiment: startTime = %g s must be finite", startTime);
        shim_log(s->logger, s->env, s->name, fmi2Error, msg);
        return fmi2Error;
    }
    FORWARD(fmi2SetupExperiment, c, toleranceDefined, tolerance, startTime, stopTimeDefined, stopTime);
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) { FORWARD0(fmi2EnterInitializationMode, c); }

fmi2Status fmi2ExitInitializationMode(fmi2Component c) { FORWARD0(fmi2ExitInitializationMode, c); }

fmi2Status fmi2Terminate(fmi2Component c) { FORWARD0(fmi2Terminate, c); }

fmi2Status fmi2Reset(fmi2Component c)
{
    Shim *s = (Shim *)c;
    if (!s || s->magic != SHIM_MAGIC) return fmi2Error;
    if (s->poisoned) {
        int renewed = s->inner_failed;
        if (renew_inner(s, "fmi2Reset") != 0) return fmi2Error;
        s->poisoned = NULL;
        if (renewed) return fmi2OK; /* a new instance is reset */
    }
    FORWARD0(fmi2Reset, c);
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[])
{
    FORWARD(fmi2GetReal, c, vr, nvr, value);
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[])
{
    FORWARD(fmi2GetInteger, c, vr, nvr, value);
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[])
{
    FORWARD(fmi2GetBoolean, c, vr, nvr, value);
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[])
{
    FORWARD(fmi2GetString, c, vr, nvr, value);
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[])
{
    FORWARD(fmi2SetReal, c, vr, nvr, value);
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[])
{
    FORWARD(fmi2SetInteger, c, vr, nvr, value);
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Boolean value[])
{
    FORWARD(fmi2SetBoolean, c, vr, nvr, value);
}

/* 1 if s is well-formed UTF-8 (RFC 3629: no overlong forms, no surrogates, at most U+10FFFF) */
static int valid_utf8(const unsigned char *p)
{
    while (*p) {
        unsigned c = *p++;
        int more = c < 0x80 ? 0 : (c & 0xE0) == 0xC0 ? 1 : (c & 0xF0) == 0xE0 ? 2 : (c & 0xF8) == 0xF0 ? 3 : -1;
        if (more < 0 || c == 0xC0 || c == 0xC1 || c > 0xF4) return 0;
        unsigned cp = c & (0x7F >> more);
        for (int k = 0; k < more; k++, p++) {
            if ((*p & 0xC0) != 0x80) return 0;
            cp = (cp << 6) | (*p & 0x3F);
        }
        if (more == 2 && (cp < 0x800 || (cp >= 0xD800 && cp <= 0xDFFF))) return 0;
        if (more == 3 && (cp < 0x10000 || cp > 0x10FFFF)) return 0;
    }
    return 1;
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[])
{
    Shim *s = (Shim *)c;
    char msg[SHIM_MSG];
    if (refuse(s, "fmi2SetString")) return fmi2Error;
    for (size_t i = 0; i < nvr; i++) {
        if (!vr || !value || !value[i] || !valid_utf8((const unsigned char *)value[i])) {
            snprintf(msg, sizeof msg, "IHMPCControllerPy: fmi2SetString: the value for value reference %u is %s",
                     vr ? (unsigned)vr[i] : 0u, value && value[i] ? "not valid UTF-8" : "NULL");
            shim_log(s->logger, s->env, s->name, fmi2Error, msg);
            return fmi2Error;
        }
    }
    FORWARD(fmi2SetString, c, vr, nvr, value);
}

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) { FORWARD(fmi2GetFMUstate, c, FMUstate); }

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate)
{
    Shim *s = (Shim *)c;
    if (!s || s->magic != SHIM_MAGIC) return fmi2Error;
    if (refuse_state_call(s, "fmi2SetFMUstate")) return fmi2Error;
    const char *poisoned = s->poisoned;
    s->poisoned = NULL;
    unsigned long errors = s->errors_logged;
    fmi2Status status = checked(s, "fmi2SetFMUstate", inner.fmi2SetFMUstate(s->inner, FMUstate));
    /* the slave refuses a state by logging why and keeping its own (an exception would end it) */
    if (status == fmi2OK && s->errors_logged != errors) status = fmi2Error;
    if (status != fmi2OK && !s->poisoned) s->poisoned = poisoned; /* still in the error state */
    return status;
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    /* a state is a Python object of its own: it can be released after a Python error too */
    Shim *s = (Shim *)c;
    if (!s || s->magic != SHIM_MAGIC) return fmi2Error;
    if (!FMUstate || !*FMUstate) return fmi2OK;
    if (renew_inner(s, "fmi2FreeFMUstate") != 0) return fmi2Error;
    fmi2Status status = inner.fmi2FreeFMUstate ? inner.fmi2FreeFMUstate(s->inner, FMUstate) : fmi2Error;
    if (status == fmi2OK) *FMUstate = NULL;
    return status == fmi2Fatal ? fmi2Error : status;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size)
{
    Shim *s = (Shim *)c;
    if (refuse_state_call(s, "fmi2SerializedFMUstateSize")) return fmi2Error;
    return checked(s, "fmi2SerializedFMUstateSize", inner.fmi2SerializedFMUstateSize(s->inner, FMUstate, size));
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[], size_t size)
{
    Shim *s = (Shim *)c;
    if (refuse_state_call(s, "fmi2SerializeFMUstate")) return fmi2Error;
    return checked(s, "fmi2SerializeFMUstate", inner.fmi2SerializeFMUstate(s->inner, FMUstate, serializedState, size));
}

/* The slave refuses serialized bytes by returning a marker state (an exception would end the instance)
 * whose own bytes are REFUSED_MAGIC and the reason: 1 (the reason logged as an error) for such a state. */
#define REFUSED_MAGIC "IHMPCControllerPy-refused\n"
static int refused_state(Shim *s, fmi2FMUstate state)
{
    size_t n = 0, magic = sizeof REFUSED_MAGIC - 1;
    if (!state || inner.fmi2SerializedFMUstateSize(s->inner, state, &n) != fmi2OK || n < magic) return 0;
    char head[sizeof REFUSED_MAGIC + SHIM_MSG];
    if (n > magic + SHIM_MSG - 1) { /* a real state is longer than a reason; read only its head if it is one */
        char *all = (char *)malloc(n);
        if (!all) return 0;
        int is_marker = inner.fmi2SerializeFMUstate(s->inner, state, (fmi2Byte *)all, n) == fmi2OK &&
                        memcmp(all, REFUSED_MAGIC, magic) == 0;
        if (is_marker) snprintf(head, sizeof head, "%.*s", (int)(SHIM_MSG - 1), all + magic);
        free(all);
        if (!is_marker) return 0;
    } else {
        if (inner.fmi2SerializeFMUstate(s->inner, state, (fmi2Byte *)head, n) != fmi2OK ||
            memcmp(head, REFUSED_MAGIC, magic) != 0)
            return 0;
        memmove(head, head + magic, n - magic);
        head[n - magic] = '\0';
    }
    shim_log(s->logger, s->env, s->name, fmi2Error, head);
    return 1;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *FMUstate)
{
    Shim *s = (Shim *)c;
    if (refuse_state_call(s, "fmi2DeSerializeFMUstate")) return fmi2Error;
    fmi2Status status = checked(s, "fmi2DeSerializeFMUstate",
                                inner.fmi2DeSerializeFMUstate(s->inner, serializedState, size, FMUstate));
    if (status == fmi2OK && refused_state(s, *FMUstate)) {
        inner.fmi2FreeFMUstate(s->inner, FMUstate);
        *FMUstate = NULL;
        return fmi2Error;
    }
    return status;
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[], size_t nUnknown,
                                        const fmi2ValueReference vKnown_ref[], size_t nKnown,
                                        const fmi2Real dvKnown[], fmi2Real dvUnknown[])
{
    FORWARD(fmi2GetDirectionalDerivative, c, vUnknown_ref, nUnknown, vKnown_ref, nKnown, dvKnown, dvUnknown);
}

/* ------------------------------------------------------------------ model exchange (not provided) */
fmi2Status fmi2EnterEventMode(fmi2Component c) { FORWARD0(fmi2EnterEventMode, c); }

fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo *eventInfo)
{
    FORWARD(fmi2NewDiscreteStates, c, eventInfo);
}

fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c) { FORWARD0(fmi2EnterContinuousTimeMode, c); }

fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi2Boolean *enterEventMode, fmi2Boolean *terminateSimulation)
{
    FORWARD(fmi2CompletedIntegratorStep, c, noSetFMUStatePriorToCurrentPoint, enterEventMode, terminateSimulation);
}

fmi2Status fmi2SetTime(fmi2Component c, fmi2Real time) { FORWARD(fmi2SetTime, c, time); }

fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t nx)
{
    FORWARD(fmi2SetContinuousStates, c, x, nx);
}

fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real derivatives[], size_t nx)
{
    FORWARD(fmi2GetDerivatives, c, derivatives, nx);
}

fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real eventIndicators[], size_t ni)
{
    FORWARD(fmi2GetEventIndicators, c, eventIndicators, ni);
}

fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t nx)
{
    FORWARD(fmi2GetContinuousStates, c, x, nx);
}

fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real x_nominal[], size_t nx)
{
    FORWARD(fmi2GetNominalsOfContinuousStates, c, x_nominal, nx);
}

/* ------------------------------------------------------------------ co-simulation */
fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[])
{
    FORWARD(fmi2SetRealInputDerivatives, c, vr, nvr, order, value);
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[])
{
    FORWARD(fmi2GetRealOutputDerivatives, c, vr, nvr, order, value);
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint)
{
    Shim *s = (Shim *)c;
    char msg[SHIM_MSG];
    if (refuse(s, "fmi2DoStep")) return fmi2Error;
    if (!isfinite(currentCommunicationPoint) || !isfinite(communicationStepSize) || !(communicationStepSize > 0)) {
        snprintf(msg, sizeof msg, "IHMPCControllerPy: fmi2DoStep: currentCommunicationPoint = %g s and "
                 "communicationStepSize = %g s must be finite, the step > 0", currentCommunicationPoint,
                 communicationStepSize);
        shim_log(s->logger, s->env, s->name, fmi2Error, msg);
        return fmi2Error;
    }
    FORWARD(fmi2DoStep, c, currentCommunicationPoint, communicationStepSize, noSetFMUStatePriorToCurrentPoint);
}

fmi2Status fmi2CancelStep(fmi2Component c) { FORWARD0(fmi2CancelStep, c); }

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value)
{
    FORWARD(fmi2GetStatus, c, s, value);
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value)
{
    FORWARD(fmi2GetRealStatus, c, s, value);
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value)
{
    FORWARD(fmi2GetIntegerStatus, c, s, value);
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value)
{
    FORWARD(fmi2GetBooleanStatus, c, s, value);
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value)
{
    FORWARD(fmi2GetStringStatus, c, s, value);
}
