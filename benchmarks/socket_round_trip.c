/*
 * The floor of one lockstep exchange: a parent and a child process on one CPU, as the SITL
 * simulator and firmware run, hand a HIL_SENSOR-sized message and a HIL_ACTUATOR_CONTROLS-sized
 * answer back and forth, each waiting in poll() as the two sides of the lockstep do. Nothing is
 * computed: what one exchange costs is the two context switches and the system calls alone.
 *
 *   tcp   over a loopback TCP connection with TCP_NODELAY (the simulator link PX4's SITL uses)
 *   unix  over a Unix-domain stream socket pair
 *   udp   no exchange: one 60-byte datagram sent to a local UDP socket, as the firmware sends
 *         each telemetry message to the ground station (the receiver is never woken)
 *
 * Usage: socket_round_trip tcp|unix|udp N [CPU]   (prints the mean microseconds per exchange or send)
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

enum { SENSOR_BYTES = 77, CONTROLS_BYTES = 93, TELEMETRY_BYTES = 60 }; /* MAVLink 2 frame sizes */

static double now_us(void)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return 1e6 * (double)t.tv_sec + 1e-3 * (double)t.tv_nsec;
}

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

/* The two connected ends of the link: fds[0] the simulator's, fds[1] the firmware's (the child's). */
static int tcp_pair(int fds[2])
{
    int one = 1;
    int server = socket(AF_INET, SOCK_STREAM, 0);
    struct sockaddr_in addr;
    socklen_t len = sizeof(addr);
    memset(&addr, 0, sizeof(addr));
    addr.sin_family = AF_INET;
    addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    if (server < 0 || bind(server, (struct sockaddr *)&addr, sizeof(addr)) != 0 || listen(server, 1) != 0 ||
        getsockname(server, (struct sockaddr *)&addr, &len) != 0) {
        return -1;
    }
    fds[1] = socket(AF_INET, SOCK_STREAM, 0);
    if (fds[1] < 0 || connect(fds[1], (struct sockaddr *)&addr, sizeof(addr)) != 0) {
        return -1;
    }
    fds[0] = accept(server, NULL, NULL);
    close(server);
    if (fds[0] < 0) {
        return -1;
    }
    setsockopt(fds[0], IPPROTO_TCP, TCP_NODELAY, &one, sizeof(one));
    setsockopt(fds[1], IPPROTO_TCP, TCP_NODELAY, &one, sizeof(one));
    return 0;
}

static int round_trips(int fds[2], long n, double *us)
{
    pid_t child = fork();
    long i;
    int status;
    double t0;
    if (child < 0) {
        return -1;
    }
    if (child == 0) { /* the firmware's side: answer each message */
        close(fds[0]);
        for (i = 0; i < n; ++i) {
            if (exchange(fds[1], CONTROLS_BYTES, SENSOR_BYTES, 0) != 0) {
                _exit(1);
            }
        }
        _exit(0);
    }
    close(fds[1]);
    t0 = now_us();
    for (i = 0; i < n; ++i) { /* the simulator's side: send, wait for the answer */
        if (exchange(fds[0], SENSOR_BYTES, CONTROLS_BYTES, 1) != 0) {
            return -1;
        }
    }
    *us = (now_us() - t0) / (double)n;
    if (waitpid(child, &status, 0) != child || !WIFEXITED(status) || WEXITSTATUS(status) != 0) {
        return -1;
    }
    return 0;
}

static int datagram_sends(long n, double *us)
{
    int rx = socket(AF_INET, SOCK_DGRAM, 0);
    int tx = socket(AF_INET, SOCK_DGRAM, 0);
    int big = 1 << 24;
    struct sockaddr_in addr;
    socklen_t len = sizeof(addr);
    char buf[TELEMETRY_BYTES];
    long i;
    double t0;
    memset(buf, 0x55, sizeof(buf));
    memset(&addr, 0, sizeof(addr));
    addr.sin_family = AF_INET;
    addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    if (rx < 0 || tx < 0 || bind(rx, (struct sockaddr *)&addr, sizeof(addr)) != 0 ||
        getsockname(rx, (struct sockaddr *)&addr, &len) != 0 ||
        connect(tx, (struct sockaddr *)&addr, sizeof(addr)) != 0) {
        return -1;
    }
    setsockopt(rx, SOL_SOCKET, SO_RCVBUF, &big, sizeof(big));
    t0 = now_us();
    for (i = 0; i < n; ++i) { /* a full receive buffer drops the datagram: the send costs the same */
        if (send(tx, buf, sizeof(buf), 0) != (ssize_t)sizeof(buf)) {
            return -1;
        }
    }
    *us = (now_us() - t0) / (double)n;
    return 0;
}

int main(int argc, char **argv)
{
    long n = argc > 2 ? atol(argv[2]) : 0;
    double us = 0.0;
    int fds[2];
    int ok;
    if (argc < 3 || n <= 0 ||
        (strcmp(argv[1], "tcp") != 0 && strcmp(argv[1], "unix") != 0 && strcmp(argv[1], "udp") != 0)) {
        fprintf(stderr, "usage: socket_round_trip tcp|unix|udp N [CPU] (N > 0)\n");
        return 2;
    }
    if (argc > 3) {
        cpu_set_t cpus;
        CPU_ZERO(&cpus);
        CPU_SET(atoi(argv[3]), &cpus);
        if (sched_setaffinity(0, sizeof(cpus), &cpus) != 0) { /* inherited by the child */
            perror("sched_setaffinity");
            return 1;
        }
    }
    if (strcmp(argv[1], "udp") == 0) {
        ok = datagram_sends(n, &us);
    } else if (strcmp(argv[1], "tcp") == 0) {
        ok = tcp_pair(fds) == 0 ? round_trips(fds, n, &us) : -1;
    } else {
        ok = socketpair(AF_UNIX, SOCK_STREAM, 0, fds) == 0 ? round_trips(fds, n, &us) : -1;
    }
    if (ok != 0) {
        perror(argv[1]);
        return 1;
    }
    printf("%.3f\n", us);
    return 0;
}
