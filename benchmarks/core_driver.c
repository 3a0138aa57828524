/* Times lqg_core_step on the host: a fixed synthetic IMU sequence, N steps, CLOCK_MONOTONIC. */
#define _POSIX_C_SOURCE 199309L
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "lqg_core.h"

int main(int argc, char **argv)
{
    long n = argc > 1 ? atol(argv[1]) : 200000;
    long i;
    lqg_core_t core;
    lqg_input_t in;
    lqg_output_t out;
    struct timespec t0, t1;
    unsigned long check = 0;
    lqg_core_init(&core);
    memset(&in, 0, sizeof(in));
    in.armed = 1;
    clock_gettime(CLOCK_MONOTONIC, &t0);
    for (i = 0; i < n; ++i) {
        in.gyro[0] = (int16_t)((i * 37) % 200 - 100);
        in.gyro[1] = (int16_t)((i * 53) % 160 - 80);
        in.gyro[2] = (int16_t)((i * 29) % 120 - 60);
        in.accel[0] = (int16_t)((i * 17) % 60 - 30);
        in.accel[1] = (int16_t)((i * 13) % 60 - 30);
        in.accel[2] = (int16_t)(-4095 + (i * 7) % 40 - 20);
        in.mag[0] = (int16_t)(70 + (i * 3) % 10 - 5);
        in.mag[1] = (int16_t)(5 + (i * 5) % 10 - 5);
        in.mag[2] = (int16_t)(143 + (i * 11) % 10 - 5);
        lqg_core_step(&core, &in, &out);
        check += out.rotor[0];
    }
    clock_gettime(CLOCK_MONOTONIC, &t1);
    printf("%.1f %lu\n", ((double)(t1.tv_sec - t0.tv_sec) * 1e9 + (double)(t1.tv_nsec - t0.tv_nsec)) / (double)n,
           check);
    return 0;
}
