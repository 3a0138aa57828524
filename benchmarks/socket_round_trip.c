/*
 * The floor of one lockstep exchange: a parent and a child process on one CPU, as the SITL
 * simulator and firmware run, hand a HIL_SENSOR-sized message and a HIL_ACTUATOR_CONTROLS-sized
 * answer back and forth over a loopback TCP connection with TCP_NODELAY, each waiting in poll()
 * as the two sides of the lockstep do. Nothing is computed: what one exchange costs is the two
 * context switches and the system calls alone.
 *
 * Usage: socket_round_trip N [CPU]   (prints the mean microseconds per exchange)
 */
#define _GNU_SOURCE
#include <arpa/inet.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <poll.h>
#include <sched.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <time.h>
#include <unistd.h>

enum { SENSOR_BYTES = 77, CONTROLS_BYTES = 93 }; /* MAVLink 2 frames of HIL_SENSOR and HIL_ACTUATOR_CONTROLS */

static int exchange(int fd, size_t out, size_t in, int send_first)
{
    char buf[256];
    size_t got = 0;
    memset(buf, 0x55, sizeof(buf));
    if (send_first && send(fd, buf, out, 0) != (ssize_t)out) {
        return -1;
    }
    while (got < in) {
        struct pollfd p = { fd, POLLIN, 0 };
        ssize_t r;
        if (poll(&p, 1, 5000) != 1) {
            return -1;
        }
        r = recv(fd, buf, sizeof(buf), 0);
        if (r <= 0) {
            return -1;
        }
        got += (size_t)r;
    }
    if (!send_first && send(fd, buf, out, 0) != (ssize_t)out) {
        return -1;
    }
    return 0;
}

int main(int argc, char **argv)
{
    long n = argc > 1 ? atol(argv[1]) : 100000;
    int one = 1;
    int server = socket(AF_INET, SOCK_STREAM, 0);
    struct sockaddr_in addr;
    socklen_t len = sizeof(addr);
    struct timespec t0, t1;
    long i;
    pid_t child;
    int conn;
    int status;
    if (argc > 2) {
        cpu_set_t cpus;
        CPU_ZERO(&cpus);
        CPU_SET(atoi(argv[2]), &cpus);
        if (sched_setaffinity(0, sizeof(cpus), &cpus) != 0) { /* inherited by the child */
            perror("sched_setaffinity");
            return 1;
        }
    }
    memset(&addr, 0, sizeof(addr));
    addr.sin_family = AF_INET;
    addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    if (n <= 0 || server < 0 || bind(server, (struct sockaddr *)&addr, sizeof(addr)) != 0 || listen(server, 1) != 0 ||
        getsockname(server, (struct sockaddr *)&addr, &len) != 0) {
        fprintf(stderr, "usage: socket_round_trip N [CPU] (N > 0); or no loopback socket\n");
        return 2;
    }
    child = fork();
    if (child == 0) { /* the firmware's side: answer each message */
        int fd = socket(AF_INET, SOCK_STREAM, 0);
        if (fd < 0 || connect(fd, (struct sockaddr *)&addr, sizeof(addr)) != 0) {
            return 1;
        }
        setsockopt(fd, IPPROTO_TCP, TCP_NODELAY, &one, sizeof(one));
        for (i = 0; i < n; ++i) {
            if (exchange(fd, CONTROLS_BYTES, SENSOR_BYTES, 0) != 0) {
                return 1;
            }
        }
        return 0;
    }
    conn = accept(server, NULL, NULL);
    if (child < 0 || conn < 0) {
        perror("fork or accept");
        return 1;
    }
    setsockopt(conn, IPPROTO_TCP, TCP_NODELAY, &one, sizeof(one));
    clock_gettime(CLOCK_MONOTONIC, &t0);
    for (i = 0; i < n; ++i) { /* the simulator's side: send, wait for the answer */
        if (exchange(conn, SENSOR_BYTES, CONTROLS_BYTES, 1) != 0) {
            fprintf(stderr, "exchange %ld failed\n", i);
            return 1;
        }
    }
    clock_gettime(CLOCK_MONOTONIC, &t1);
    if (waitpid(child, &status, 0) != child || !WIFEXITED(status) || WEXITSTATUS(status) != 0) {
        fprintf(stderr, "the answering process failed\n");
        return 1;
    }
    printf("%.3f\n", (1e6 * (double)(t1.tv_sec - t0.tv_sec) + 1e-3 * (double)(t1.tv_nsec - t0.tv_nsec)) / (double)n);
    return 0;
}
