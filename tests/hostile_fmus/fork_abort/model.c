/* fork_abort: a first-order plant whose doStep forks a child that sleeps forever, then aborts, at step fault_step of trial fault_trial */
#define _GNU_SOURCE
#include <signal.h>
#include <stdlib.h>
#include <unistd.h>

#include "step_fault.h"

static int fault(Instance *m) {
    FAULT_LOG(m, "fork() a sleeper, then abort()");
    pid_t child = fork();
    if (child == 0)
        for (;;) pause();   /* the grandchild: outlives its parent unless killed */
    inst_log(m, ST_WARNING, "logStatusWarning", "forked process %ld sleeps forever; now abort()", (long)child);
    abort();
}
