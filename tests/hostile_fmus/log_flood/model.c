/* log_flood: a first-order plant whose doStep logs flood_lines lines at step fault_step of trial fault_trial */
#define _GNU_SOURCE
#include <stdio.h>

#include "step_fault.h"

static int fault(Instance *m) {
    char what[64];
    snprintf(what, sizeof what, "%ld log lines", m->d.flood_lines);
    FAULT_LOG(m, what);
    for (long i = 0; i < m->d.flood_lines; i++)
        inst_log(m, ST_WARNING, "logStatusWarning", "flood line %ld of %ld", i + 1, m->d.flood_lines);
    return ST_OK;
}
