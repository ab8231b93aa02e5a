/* The machine's own floor for a periodic loop: clock_nanosleep to absolute deadlines on CLOCK_MONOTONIC, as
 * the daemon's timerfd ticks are, with no work. Built and run by bench/realtime.py (cc -O2).
 *
 *     floor PERIOD_NS SECONDS   →   one JSON line: ticks, missed, lateness p50/p99/max in ms
 *
 * A wake-up that finds later deadlines passed counts them as missed and takes the latest (as the daemon's
 * PeriodicTicker does with the timerfd's expiration count); lateness is wake-up − that deadline. */
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

static int64_t now_ns(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (int64_t)ts.tv_sec * 1000000000 + ts.tv_nsec;
}

static int cmp(const void *a, const void *b) {
    int64_t x = *(const int64_t *)a, y = *(const int64_t *)b;
    return (x > y) - (x < y);
}

int main(int argc, char **argv) {
    if (argc != 3) {
        fprintf(stderr, "usage: floor PERIOD_NS SECONDS\n");
        return 2;
    }
    int64_t period = atoll(argv[1]);
    double seconds = atof(argv[2]);
    if (period <= 0 || seconds <= 0) {
        fprintf(stderr, "period and seconds must be positive\n");
        return 2;
    }
    size_t cap = (size_t)(seconds * 1e9 / period) + 2;
    int64_t *late = malloc(cap * sizeof *late);
    if (late == NULL) {
        fprintf(stderr, "out of memory\n");
        return 1;
    }
    int64_t deadline = now_ns() + period, end = deadline + (int64_t)(seconds * 1e9);
    size_t ticks = 0;
    long long missed = 0;
    while (deadline < end && ticks < cap) {
        struct timespec ts = {deadline / 1000000000, deadline % 1000000000};
        while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, NULL) != 0) {
        }
        int64_t wake = now_ns(), passed = (wake - deadline) / period;
        missed += passed;
        deadline += passed * period;
        late[ticks++] = wake - deadline;
        deadline += period;
    }
    qsort(late, ticks, sizeof *late, cmp);
    printf("{\"ticks\": %zu, \"missed\": %lld, \"lateness_p50_ms\": %.6f, \"lateness_p99_ms\": %.6f, "
           "\"lateness_max_ms\": %.6f}\n", ticks, missed, late[ticks / 2] / 1e6, late[ticks * 99 / 100] / 1e6,
           late[ticks - 1] / 1e6);
    free(late);
    return 0;
}
