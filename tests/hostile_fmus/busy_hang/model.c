/* busy_hang: a first-order plant whose doStep spins forever (a busy loop) at step fault_step of trial fault_trial */
#define _GNU_SOURCE
#include <stdint.h>

#include "step_fault.h"

static int fault(Instance *m) {
    FAULT_LOG(m, "a busy loop that never ends");
    for (volatile uint64_t spin = 0;; spin++) {}
}
