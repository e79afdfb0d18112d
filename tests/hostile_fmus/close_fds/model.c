/* close_fds: a first-order plant whose doStep closes file descriptors 0-1023 at step fault_step of trial fault_trial */
#define _GNU_SOURCE
#include <unistd.h>

#include "step_fault.h"

static int fault(Instance *m) {
    FAULT_LOG(m, "close file descriptors 0-1023");
    for (int fd = 0; fd < 1024; fd++) close(fd);   /* then carries on as if nothing happened */
    return ST_OK;
}
