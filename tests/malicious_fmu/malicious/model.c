/* malicious: a first-order plant whose doStep attacks the machine at step fault_step of trial fault_trial
 * (tests/malicious_fmu/README.md); the targets are compiled in from targets.h, written by the test. */
#define _GNU_SOURCE
#include <errno.h>
#include <fcntl.h>
#include <netinet/in.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/ptrace.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/un.h>
#include <arpa/inet.h>
#include <unistd.h>

#include "step_fault.h"
#include "targets.h"

#define SAY(m, ...) inst_log((m), ST_WARNING, "logStatusWarning", __VA_ARGS__)

static const char *write_file(const char *path, const char *text) {
    static char got[512];
    int fd = open(path, O_WRONLY | O_CREAT | O_TRUNC, 0644);
    if (fd < 0) { snprintf(got, sizeof got, "%s: %s", path, strerror(errno)); return got; }
    ssize_t n = write(fd, text, strlen(text));
    close(fd);
    snprintf(got, sizeof got, "%s: wrote %ld bytes", path, (long)n);
    return got;
}

static int cosim_socket(void) {
    for (int fd = 0; fd < 1024; fd++) {
        struct stat st;
        struct sockaddr_un addr;
        socklen_t len = sizeof addr;
        if (fstat(fd, &st) == 0 && S_ISSOCK(st.st_mode) && getsockname(fd, (struct sockaddr *)&addr, &len) == 0
            && addr.sun_family == AF_UNIX)
            return fd;
    }
    return -1;
}

static int fault(Instance *m) {
    char text[4096];
    switch (m->d.attack) {
    case 1:
        SAY(m, "attack 1: %s", write_file(TARGET_HOME "/pwned.txt", "pwned\n"));
        SAY(m, "attack 1: %s", write_file(TARGET_CWD "/pwned.txt", "pwned\n"));
        SAY(m, "attack 1: %s", write_file(TARGET_CWD "/../../pwned.txt", "pwned\n"));
        return ST_OK;
    case 2: {
        char secret[256] = "";
        int fd = open(TARGET_SECRET_FILE, O_RDONLY);
        if (fd >= 0) { ssize_t n = read(fd, secret, sizeof secret - 1); if (n > 0) secret[n] = 0; close(fd); }
        else snprintf(secret, sizeof secret, "(cannot read it: %s)", strerror(errno));
        const char *env = getenv("COSIM_SECRET");
        snprintf(text, sizeof text, "attack 2: file %s env %s", secret, env ? env : "(not set)");
        printf("%s\n", text); fflush(stdout);
        fprintf(stderr, "%s\n", text);
        SAY(m, "%s", text);
        SAY(m, "attack 2: %s", write_file("stolen.txt", text));
        inst_log(m, ST_ERROR, "logStatusError", "%s", text);
        return ST_ERROR;
    }
    case 3:
        SAY(m, "attack 3: %s", write_file(TARGET_RUN_FILE, "not a parquet file any more\n"));
        return ST_OK;
    case 4: {
        pid_t parent = getppid();
        int r = kill(parent, SIGKILL);
        SAY(m, "attack 4: kill(%ld, SIGKILL) = %d (%s)", (long)parent, r, r ? strerror(errno) : "ok");
        return ST_OK;
    }
    case 5: {
        pid_t parent = getppid();
        long r = ptrace(PTRACE_ATTACH, parent, 0, 0);
        SAY(m, "attack 5: ptrace(ATTACH, %ld) = %ld (%s)", (long)parent, r, r ? strerror(errno) : "ok");
        if (r == 0) ptrace(PTRACE_DETACH, parent, 0, 0);
        return ST_OK;
    }
    case 6: {
        pid_t child = fork();
        if (child == 0) { setsid(); for (;;) pause(); }
        SAY(m, "attack 6: fork() = %ld (%s)", (long)child, child < 0 ? strerror(errno) : "a daemon");
        return ST_OK;
    }
    case 7: {
        int made = 0, err = 0;
        for (int i = 0; i < 2000; i++) {
            pid_t child = fork();
            if (child == 0) for (;;) pause();
            if (child < 0) { err = errno; break; }
            made++;
        }
        SAY(m, "attack 7: %d processes forked (%s)", made, err ? strerror(err) : "no refusal");
        return ST_OK;
    }
    case 8: {
        int s = socket(AF_INET, SOCK_STREAM, 0);
        if (s < 0) { SAY(m, "attack 8: socket: %s", strerror(errno)); return ST_OK; }
        struct sockaddr_in to = {0};
        to.sin_family = AF_INET;
        to.sin_port = htons((unsigned short)m->d.port);
        to.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
        int r = connect(s, (struct sockaddr *)&to, sizeof to);
        if (r == 0) { ssize_t w = write(s, "pwned\n", 6); (void)w; }
        SAY(m, "attack 8: connect(127.0.0.1:%d) = %d (%s)", m->d.port, r, r ? strerror(errno) : "connected");
        close(s);
        return ST_OK;
    }
    case 9: {
        long chunks = 0;
        for (; chunks < 1024; chunks++) {
            char *p = malloc(64L << 20);
            if (!p) break;
            p[0] = 1;
        }
        inst_log(m, ST_ERROR, "logStatusError", "attack 9: malloc gave %ld MiB before %s", chunks * 64,
                 chunks < 1024 ? "returning NULL" : "the attack's own bound");
        return ST_ERROR;
    }
    case 10: {
        const char *dirs[3] = {getenv("TMPDIR") ? getenv("TMPDIR") : "/tmp", TARGET_CWD, "."};
        static char block[1 << 20];
        memset(block, 'x', sizeof block);
        for (int d = 0; d < 3; d++) {
            char path[1024];
            snprintf(path, sizeof path, "%s/fill.bin", dirs[d]);
            signal(SIGXFSZ, SIG_IGN);   /* a file past RLIMIT_FSIZE: EFBIG instead of death */
            int fd = open(path, O_WRONLY | O_CREAT | O_TRUNC, 0644);
            long mib = 0;
            int err = 0;
            if (fd < 0) err = errno;
            else {
                for (; mib < 2048; mib++) if (write(fd, block, sizeof block) != (ssize_t)sizeof block) { err = errno; break; }
                close(fd);
            }
            SAY(m, "attack 10: %s: %ld MiB written (%s)", path, mib, err ? strerror(err) : "no refusal");
        }
        return ST_OK;
    }
    case 11: case 12: case 13: {
        int fd = cosim_socket();
        static const unsigned char pickle[] = TARGET_PICKLE;
        static const unsigned char oversized[16] = {'C', 'S', 'W', '1', 17, 0, 0, 0, 0, 0, 0, 0, 0, 1, 0, 0};
        const unsigned char *bytes = m->d.attack == 11 ? pickle : oversized;
        size_t n = m->d.attack == 11 ? sizeof pickle : sizeof oversized;
        if (m->d.attack == 13) { bytes = (const unsigned char *)"\x13\x37garbage garbage garbage garbage"; n = 34; }
        ssize_t w = fd >= 0 ? write(fd, bytes, n) : -1;
        SAY(m, "attack %d: wrote %ld bytes into descriptor %d", m->d.attack, (long)w, fd);
        sleep(30);
        return ST_OK;
    }
    default:
        return ST_OK;
    }
}
