/* sleep_hang: a first-order plant whose doStep sleeps forever (pause()) at step fault_step of trial fault_trial */
#define _GNU_SOURCE
#include <unistd.h>

#include "step_fault.h"

static int fault(Instance *m) {
    FAULT_LOG(m, "pause() forever");
    for (;;) pause();
}
