/* huge_alloc: a first-order plant whose doStep asks calloc for 2^60 bytes at step fault_step of trial fault_trial */
#define _GNU_SOURCE
#include <stdlib.h>

#include "step_fault.h"

static int fault(Instance *m) {
    FAULT_LOG(m, "calloc of 2^60 bytes");
    void *block = calloc((size_t)1 << 60, 1);   /* no machine has an exabyte: NULL, deterministically */
    if (!block) {
        inst_log(m, ST_ERROR, "logStatusError", "out of memory: calloc of 2^60 bytes returned NULL");
        return ST_ERROR;
    }
    free(block);
    return ST_OK;
}
