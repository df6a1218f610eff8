/* Fuzz of the native FMUs' saved state: fmi2DeSerializeFMUstate / fmi2SetFMUstate then fmi2DoStep on
 * altered states of the controller (IHMPCController) and the plant (RotaryPendulum), in a process of
 * its own so that a crash is a failed test, not a dead test runner.
 *
 * usage: state_fuzz CTRL_LIB CTRL_GUID CTRL_RES PLANT_LIB PLANT_GUID PLANT_RES SEED CASES
 *        state_fuzz layout      (the blob offsets of the fields, "name offset" per line)
 * Compile with -I <controller's sources/> -I <plant's sources/> (the FMUs ship them): the field
 * offsets come from their headers.
 *
 * A closed loop (balance, 2 ms) saves states of both FMUs; each case alters one of them (random byte
 * flips, a truncation, an out-of-range value written into a known field with the checksum made right
 * again, or a pointer state overwritten in memory) and gives it to a second instance.  Wanted: no
 * crash (the sanitizers' build reports any memory error), and either fmi2Error with the instance's
 * outputs unchanged, or an accepted state whose next five steps give finite outputs, the controller's
 * Vm within its limits.  Prints one summary line; exit 0, 1 on a violation (printed), 2 on setup.
 */
#include <math.h>
#include <stdint.h>

#include "host_common.h"
#include "ihmpc_fmu_model.h"
#include "pendulum.h"
#include "rp_variables.h"

#define HEADER 96 /* fmukit's saved-state header (tests/fmi_host.py STATE_HEADER) */
#define TIME_AT 24 /* its double `time` */
#define H 0.002

typedef struct {
    const char *name;
    size_t offset; /* in the blob */
    int is_int;
    int count; /* array elements */
} Field;

#define CF(name, member, is_int, count)                                                                      \
    { name, HEADER + offsetof(IHMPCModel, member) - offsetof(IHMPCModel, v), is_int, count }
static const Field CTRL_FIELDS[] = {
    CF("Vm", v.Vm, 0, 1), CF("mode_out", v.mode, 1, 1), CF("cost", v.cost, 0, 1), CF("qp_status", v.qp_status, 1, 1),
    CF("m", v.m, 1, 1), CF("u_min", v.u_min, 0, 1), CF("u_max", v.u_max, 0, 1), CF("du_max", v.du_max, 0, 1),
    CF("max_bad_samples", v.max_bad_samples, 1, 1), CF("start_mode", v.start_mode, 1, 1),
    CF("catch_angle", v.catch_angle, 0, 1), CF("u", rs.u, 0, 1), CF("x", rs.x, 0, IHMPC_MAX_NX),
    CF("mode", rs.mode, 1, 1), CF("bad_samples", rs.bad_samples, 1, 1), CF("catches", rs.catches, 1, 1),
    CF("theta_has_last", rs.theta_has_last, 1, 1), CF("theta_last", rs.theta_last, 0, 1),
    CF("theta_rate", rs.theta_rate, 0, 1), CF("alpha_rate", rs.alpha_rate, 0, 1),
    CF("started_balance", rs.started_balance, 1, 1), CF("sense", rs.sense, 1, IHMPC_MAX_NC),
    CF("last_Vm", rs.last.Vm, 0, 1), CF("last_qp_status", rs.last.qp_status, 1, 1),
    CF("last_fault", rs.last.fault, 1, 1), CF("sent", rs.sent, 0, IHMPC_MAX_DELAY + 1),
    CF("pending", rs.pending, 0, IHMPC_MAX_DELAY), CF("E_raised", rs.E_raised, 0, 1), CF("E_armed", rs.E_armed, 1, 1),
    CF("gate_has_good", rs.gate_has_good, 1, 1), CF("gate_bad", rs.gate_bad, 1, 1),
    CF("gate_theta", rs.gate_theta, 0, 1), CF("gate_alpha", rs.gate_alpha, 0, 1),
    CF("move_started", rs.move_started, 1, 1), CF("move_r", rs.move_r, 0, 1), CF("move_a", rs.move_a, 0, 1)};
#define PF(name, member, is_int, count) { name, HEADER + offsetof(PendulumModel, member), is_int, count }
static const Field PLANT_FIELDS[] = {
    PF("Vm", Vm, 0, 1), PF("tau_d", tau_d, 0, 1), PF("theta", theta, 0, 1), PF("alpha_true", alpha_true, 0, 1),
    PF("x", x, 0, 4), PF("spare", spare, 0, 1), PF("have_spare", have_spare, 1, 1), PF("substeps", substeps, 1, 1),
    PF("counts_theta", counts_theta, 1, 1), PF("noise_theta", noise_theta, 0, 1), PF("mp", mp, 0, 1),
    PF("mp_scale", mp_scale, 0, 1), PF("a", a, 0, 1), PF("time", time, 0, 1)};
#define N_OF(a) (sizeof(a) / sizeof((a)[0]))

static const double BAD_REALS[] = {NAN, INFINITY, -INFINITY, 1e6, -1e6, 1e9, 1e308, -1e308, 13.0, 0.0, -1.0, 5e-324};
static const int BAD_INTS[] = {-1, 2, 3, 4, 5, 7, 9, 17, 1000, 2147483647, -2147483647 - 1, 1};

static uint64_t rng_state;
static uint64_t next_random(void)
{
    uint64_t z = (rng_state += 0x9E3779B97F4A7C15ULL);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ULL;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBULL;
    return z ^ (z >> 31);
}
static size_t below(size_t n) { return (size_t)(next_random() % n); }

static void resign(unsigned char *blob, size_t size)
{
    uint64_t h = 0xcbf29ce484222325u;
    for (size_t i = 16; i < size; i++) h = (h ^ blob[i]) * 0x100000001b3u;
    memcpy(blob + 8, &h, 8);
}

static int errors_logged;
static char last_error[1024];
static void quiet_logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status, fmi2String category,
                         fmi2String message, ...)
{
    (void)env, (void)name, (void)category;
    if (status < fmi2Error) return;
    errors_logged++;
    snprintf(last_error, sizeof last_error, "%s", message); /* fmukit escapes '%': not a format here */
}

#define MAX_SAVED 8
typedef struct {
    Fmu *f;
    fmi2Component victim;
    const Field *fields;
    size_t n_fields;
    unsigned char *saved[MAX_SAVED];
    int n_saved;
    size_t size;
    fmi2FMUstate good; /* the victim's last good state */
    int is_ctrl;
} Target;

static void save_blob(Target *t, fmi2Component c)
{
    if (t->n_saved >= MAX_SAVED) return;
    fmi2FMUstate s = NULL;
    unsigned char *blob = malloc(t->size);
    if (!blob || t->f->get_state(c, &s) != fmi2OK || t->f->serialize(c, s, (fmi2Byte *)blob, t->size) != fmi2OK) {
        fprintf(stderr, "cannot save a state\n");
        exit(2);
    }
    t->f->free_state(c, &s);
    t->saved[t->n_saved++] = blob;
}

/* what the host reads: the controller's Vm and mode output, or the plant's measured angles */
static fmi2ValueReference OUT_CTRL[] = {IHMPC_VR_Vm, IHMPC_VR_delta_y_theta, IHMPC_VR_cost, IHMPC_VR_solve_time};
static fmi2ValueReference OUT_PLANT[] = {RP_VR_theta, RP_VR_alpha, RP_VR_theta_dot, RP_VR_alpha_dot};

static int read_outputs(Target *t, double out[4])
{
    return t->f->get_real(t->victim, t->is_ctrl ? OUT_CTRL : OUT_PLANT, 4, out);
}

static int violation(long k, const char *what, const char *detail)
{
    printf("VIOLATION case %ld: %s (%s)\n", k, what, detail);
    return 1;
}

/* one case; 0, or 1 on a violation; *accepted set when the state was taken */
static int fuzz_case(Target *t, long k, int *accepted, int *refused_checksum, int *steps)
{
    size_t size = t->size;
    unsigned char *blob = malloc(size + 8);
    memcpy(blob, t->saved[below((size_t)t->n_saved)], size);
    int kind = (int)below(5), via_pointer = kind == 4;
    if (kind == 0) { /* byte flips, checksum left */
        int flips = 1 + (int)below(8);
        for (int i = 0; i < flips; i++) blob[below(size)] ^= (unsigned char)(1u << below(8));
    } else if (kind == 1) { /* truncated or extended */
        size = below(2) ? below(size) : size + 1 + below(8);
    } else { /* a known field, or any state byte, altered with the checksum made right */
        if (below(4) == 0) {
            blob[HEADER + below(size - HEADER)] ^= (unsigned char)(1u << below(8));
        } else {
            const Field *fl = &t->fields[below(t->n_fields)];
            size_t width = fl->is_int ? sizeof(int) : sizeof(double);
            /* one element, or (arrays) a run of them from the first: e.g. a warm start with every row active */
            int first = fl->count > 1 && below(2) ? 0 : (int)below((size_t)fl->count);
            int last = first == 0 && fl->count > 1 ? (int)below((size_t)fl->count) : first;
            int codes = fl->count > 1 && below(2); /* a run of valid warm-start codes: too many rows active */
            for (int e = first; e <= last; e++) {
                size_t at = fl->offset + (size_t)e * width;
                if (fl->is_int) {
                    int v = codes ? (below(2) ? 1 : 3) : BAD_INTS[below(N_OF(BAD_INTS))];
                    memcpy(blob + at, &v, sizeof v);
                } else {
                    double v = BAD_REALS[below(N_OF(BAD_REALS))];
                    memcpy(blob + at, &v, sizeof v);
                }
            }
        }
        resign(blob, t->size);
    }
    double before[4], after[4];
    if (read_outputs(t, before) != fmi2OK) return violation(k, "the victim's outputs cannot be read", last_error);
    int logged = errors_logged;
    fmi2Status st;
    fmi2FMUstate s = NULL;
    if (via_pointer) { /* a state pointer whose memory was overwritten (sizes kept) */
        st = t->f->get_state(t->victim, &s);
        if (st == fmi2OK) memcpy(s, blob, t->size);
        st = st == fmi2OK ? t->f->set_state(t->victim, s) : st;
    } else {
        st = t->f->deserialize(t->victim, (const fmi2Byte *)blob, size, &s);
        if (st == fmi2OK) st = t->f->set_state(t->victim, s);
    }
    if (s) t->f->free_state(t->victim, &s);
    int rc = 0;
    if (st != fmi2OK) {
        if (errors_logged == logged || (!strstr(last_error, "state refused")))
            rc = violation(k, "a refusal without its logged reason", last_error);
        if (strstr(last_error, "'checksum'")) (*refused_checksum)++;
        if (!rc && (read_outputs(t, after) != fmi2OK || memcmp(before, after, sizeof after) != 0))
            rc = violation(k, "a refused state changed the instance", last_error);
    } else {
        *accepted = 1;
        double time;
        memcpy(&time, blob + TIME_AT, sizeof time);
        double lim[2] = {-INFINITY, INFINITY};
        fmi2ValueReference lim_vr[2] = {IHMPC_VR_u_min, IHMPC_VR_u_max};
        if (t->is_ctrl && t->f->get_real(t->victim, lim_vr, 2, lim) != fmi2OK)
            rc = violation(k, "the limits cannot be read", last_error);
        for (int i = 0; i < 5 && !rc; i++) {
            double in[3] = {0.01 * i, 0.02 - 0.001 * i, 0.0}, vm = 1.0;
            fmi2ValueReference in_vr[3] = {IHMPC_VR_theta, IHMPC_VR_alpha, IHMPC_VR_theta_ref}, p_vr = RP_VR_Vm;
            if (t->is_ctrl)
                t->f->set_real(t->victim, in_vr, 3, in);
            else
                t->f->set_real(t->victim, &p_vr, 1, &vm);
            if (t->f->do_step(t->victim, time, H, fmi2True) != fmi2OK) break; /* an error is an answer */
            time += H;
            (*steps)++;
            if (read_outputs(t, after) != fmi2OK) {
                rc = violation(k, "outputs cannot be read after an accepted step", last_error);
                break;
            }
            for (int j = 0; j < 4; j++)
                if (!isfinite(after[j])) rc = violation(k, "a non-finite output after an accepted state", "");
            double lo = fmin(lim[0], 0.0) - 1e-9, hi = fmax(lim[1], 0.0) + 1e-9;
            if (t->is_ctrl && !(after[0] >= lo && after[0] <= hi)) {
                char d[96];
                snprintf(d, sizeof d, "Vm = %g V, limits [%g, %g] V", after[0], lim[0], lim[1]);
                rc = violation(k, "Vm outside its limits after an accepted state", d);
            }
        }
    }
    free(blob);
    if (t->f->set_state(t->victim, t->good) != fmi2OK) rc = violation(k, "the good state is refused", last_error);
    return rc;
}

static int layout(void)
{
    for (size_t i = 0; i < N_OF(CTRL_FIELDS); i++) printf("controller.%s %zu\n", CTRL_FIELDS[i].name, CTRL_FIELDS[i].offset);
    for (size_t i = 0; i < N_OF(PLANT_FIELDS); i++) printf("plant.%s %zu\n", PLANT_FIELDS[i].name, PLANT_FIELDS[i].offset);
    return 0;
}

int main(int argc, char **argv)
{
    if (argc == 2 && strcmp(argv[1], "layout") == 0) return layout();
    if (argc != 9) {
        fprintf(stderr, "usage: %s CTRL_LIB CTRL_GUID CTRL_RES PLANT_LIB PLANT_GUID PLANT_RES SEED CASES\n", argv[0]);
        return 2;
    }
    rng_state = strtoull(argv[7], NULL, 10);
    long cases = atol(argv[8]);
    Fmu k, p;
    if (load_fmu(&k, argv[1]) || load_fmu(&p, argv[4])) return 2;
    fmi2CallbackFunctions cb = {quiet_logger, calloc, free, NULL, NULL};
    fmi2Component kc = k.instantiate("controller", fmi2CoSimulation, argv[2], argv[3], &cb, fmi2False, fmi2False);
    fmi2Component kv = k.instantiate("controller2", fmi2CoSimulation, argv[2], argv[3], &cb, fmi2False, fmi2False);
    fmi2Component pc = p.instantiate("plant", fmi2CoSimulation, argv[5], argv[6], &cb, fmi2False, fmi2False);
    fmi2Component pv = p.instantiate("plant2", fmi2CoSimulation, argv[5], argv[6], &cb, fmi2False, fmi2False);
    if (!kc || !kv || !pc || !pv) {
        printf("FAILED fmi2Instantiate: %s\n", last_error);
        return 2;
    }
    fmi2ValueReference start_mode = IHMPC_VR_start_mode, alpha0 = RP_VR_alpha0;
    fmi2Integer balance = 1;
    double a0 = 0.05;
    fmi2Component all[4] = {kc, kv, pc, pv};
    for (int i = 0; i < 4; i++) {
        Fmu *f = i < 2 ? &k : &p;
        if (f->setup(all[i], fmi2False, 0.0, 0.0, fmi2False, 0.0) != fmi2OK || f->enter(all[i]) != fmi2OK ||
            (i < 2 ? f->set_int(all[i], &start_mode, 1, &balance) : f->set_real(all[i], &alpha0, 1, &a0)) != fmi2OK ||
            f->exit_init(all[i]) != fmi2OK) {
            printf("FAILED initialization: %s\n", last_error);
            return 2;
        }
    }
    Target ctrl = {&k, kv, CTRL_FIELDS, N_OF(CTRL_FIELDS), {0}, 0, 0, NULL, 1};
    Target plant = {&p, pv, PLANT_FIELDS, N_OF(PLANT_FIELDS), {0}, 0, 0, NULL, 0};
    fmi2FMUstate s0 = NULL;
    k.get_state(kc, &s0);
    k.ser_size(kc, s0, &ctrl.size);
    k.free_state(kc, &s0);
    p.get_state(pc, &s0);
    p.ser_size(pc, s0, &plant.size);
    p.free_state(pc, &s0);
    /* the closed loop, states saved along it (the first ones: the QP's warm start is active) */
    fmi2ValueReference y_vr[2] = {RP_VR_theta, RP_VR_alpha}, kin_vr[2] = {IHMPC_VR_theta, IHMPC_VR_alpha};
    fmi2ValueReference kvm = IHMPC_VR_Vm, pvm = RP_VR_Vm;
    for (int n = 0; n < 1500; n++) {
        double y[2], u;
        if (p.get_real(pc, y_vr, 2, y) != fmi2OK || k.set_real(kc, kin_vr, 2, y) != fmi2OK ||
            k.do_step(kc, n * H, H, fmi2True) != fmi2OK || k.get_real(kc, &kvm, 1, &u) != fmi2OK ||
            p.set_real(pc, &pvm, 1, &u) != fmi2OK || p.do_step(pc, n * H, H, fmi2True) != fmi2OK) {
            printf("FAILED the closed loop at step %d: %s\n", n, last_error);
            return 2;
        }
        if (n == 0 || n == 2 || n == 5 || n == 20 || n == 100 || n == 400 || n == 900 || n == 1499) {
            save_blob(&ctrl, kc);
            save_blob(&plant, pc);
        }
    }
    /* the victims start from the loop's last state */
    Target *targets[2] = {&ctrl, &plant};
    for (int i = 0; i < 2; i++) {
        Target *t = targets[i];
        fmi2FMUstate s = NULL;
        if (t->f->deserialize(t->victim, (const fmi2Byte *)t->saved[t->n_saved - 1], t->size, &s) != fmi2OK ||
            t->f->set_state(t->victim, s) != fmi2OK || t->f->get_state(t->victim, &t->good) != fmi2OK) {
            printf("FAILED a good state is refused: %s\n", last_error);
            return 2;
        }
        t->f->free_state(t->victim, &s);
    }
    int accepted[2] = {0, 0}, refused[2] = {0, 0}, checksum[2] = {0, 0}, steps = 0;
    for (long c = 0; c < cases; c++) {
        int i = (int)(c & 1), took = 0;
        if (fuzz_case(targets[i], c, &took, &checksum[i], &steps)) return 1;
        accepted[i] += took;
        refused[i] += !took;
    }
    printf("state_fuzz: %ld cases; controller refused %d (checksum %d) accepted %d; plant refused %d (checksum %d) "
           "accepted %d; %d steps after accepted states\n", cases, refused[0], checksum[0], accepted[0], refused[1],
           checksum[1], accepted[1], steps);
    for (int i = 0; i < 2; i++) {
        targets[i]->f->free_state(targets[i]->victim, &targets[i]->good);
        for (int j = 0; j < targets[i]->n_saved; j++) free(targets[i]->saved[j]);
    }
    k.free_instance(kc);
    k.free_instance(kv);
    p.free_instance(pc);
    p.free_instance(pv);
    return 0;
}
