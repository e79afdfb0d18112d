/* self_stop: a first-order plant whose doStep stops its own process (SIGSTOP) at step fault_step of trial fault_trial */
#define _GNU_SOURCE
#include <signal.h>

#include "step_fault.h"

static int fault(Instance *m) {
    FAULT_LOG(m, "raise(SIGSTOP)");
    raise(SIGSTOP);   /* nobody sends SIGCONT: the process stays stopped */
    return ST_OK;
}
