/* The native controller FMU's model struct (ihmpc_fmu_model.c): the instance's own part first, then
 * the FMU state: every variable of the table (ihmpc_variables.h, generated) and the runtime's state.
 * SPDX-License-Identifier: MIT
 */
#ifndef IHMPC_FMU_MODEL_H
#define IHMPC_FMU_MODEL_H

#include "fmukit.h"
#include "ihmpc_runtime.h"
#include "ihmpc_variables.h"

typedef struct {
    ihmpc_data *data;   /* the design, read once per instance */
    ihmpc_runtime *rt;  /* made at initialization from the design and the settings */
    /* the FMU state from here on */
    IHMPCVariables v;
    ihmpc_state rs;
} IHMPCModel;

extern const char ihmpc_guid[];
extern const FKVariable ihmpc_variables[];
extern const FKModel IHMPCController_model;

/* 0 if the FMU state in m (saved in FKMode `mode`, with the settings s of its variables) is one the
 * controller can run from, else -1 with the refused field named in msg (ihmpc_state_check.c). */
int ihmpc_check_fmu_state(const IHMPCModel *m, const ihmpc_settings *s, int mode, char *msg, size_t n);

#endif
