/* The plain C spin loop the realtime worker is compared with (docs/PERFORMANCE.md):
 * absolute deadlines k*T on CLOCK_MONOTONIC, spin until each, a deadline whose successor
 * has passed too counts as missed (same rule as the worker's pacer), lateness of the ticks
 * that ran in a histogram of 1 us bins; miss events = waits that missed at least one deadline.
 * Pinned and mlockall'd like the worker; it does no work per tick.
 * Build: gcc -O2 -o spin spin.c ; run: ./spin RATE_HZ SECONDS [CPU]  (pinned to CPU) */
#define _GNU_SOURCE
#include <sched.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <sys/mman.h>
#include <time.h>

static uint64_t now(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (uint64_t)t.tv_sec * 1000000000ull + t.tv_nsec;
}

int main(int argc, char **argv) {
    double rate = argc > 1 ? atof(argv[1]) : 20000.0;
    double secs = argc > 2 ? atof(argv[2]) : 10.0;
    int cpu = argc > 3 ? atoi(argv[3]) : 1;
    cpu_set_t set;
    CPU_ZERO(&set);
    CPU_SET(cpu, &set);
    sched_setaffinity(0, sizeof set, &set);
    mlockall(MCL_CURRENT | MCL_FUTURE); /* as the worker does; best effort */
    uint64_t period = (uint64_t)(1e9 / rate), missed = 0, ran = 0, maxl = 0, events = 0, longest = 0;
    static uint64_t hist[100001];
    uint64_t next = now() + period, end = now() + (uint64_t)(secs * 1e9);
    while (next < end) {
        while (now() < next) {}
        uint64_t late = now() - next, m = late / period;
        missed += m;
        if (m) { events++; if (m > longest) longest = m; }
        uint64_t start = next + m * period;
        late = now() - start;
        if (late > maxl) maxl = late;
        hist[late / 1000 > 100000 ? 100000 : late / 1000]++;
        ran++;
        next = start + period;
    }
    uint64_t acc = 0, p50 = 0, p99 = 0;
    for (int i = 0; i <= 100000; i++) {
        acc += hist[i];
        if (!p50 && acc >= ran / 2) p50 = i;
        if (!p99 && acc >= ran * 99 / 100) { p99 = i; break; }
    }
    printf("{\"rate_hz\": %.0f, \"ticks_run\": %llu, \"missed\": %llu, \"missed_pct\": %.3f, "
           "\"miss_events\": %llu, \"longest_stall_us\": %.1f, \"lateness_p50_us\": %llu, \"lateness_p99_us\": %llu, \"lateness_max_us\": %.1f}\n",
           rate, (unsigned long long)ran, (unsigned long long)missed,
           100.0 * missed / (double)(missed + ran), (unsigned long long)events,
           longest * period / 1e3, (unsigned long long)p50,
           (unsigned long long)p99, maxl / 1e3);
    return 0;
}
