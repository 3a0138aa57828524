/*
 * Counts function calls of a library built with -finstrument-functions: every (callee, call
 * site) pair entered, with how often. Built without instrumentation itself. Used by the tests to
 * count the generated core's kernel calls in the code itself.
 */
#include <stddef.h>

#define SLOTS 8192

static void *callee[SLOTS];
static void *site[SLOTS];
static unsigned long hits[SLOTS];

void __cyg_profile_func_enter(void *fn, void *call_site) __attribute__((no_instrument_function));
void __cyg_profile_func_exit(void *fn, void *call_site) __attribute__((no_instrument_function));

void __cyg_profile_func_enter(void *fn, void *call_site)
{
    size_t h = (((size_t)fn >> 2) ^ ((size_t)call_site >> 1)) % SLOTS;
    size_t i;
    for (i = 0; i < SLOTS; ++i, h = (h + 1) % SLOTS) {
        if (hits[h] == 0 || (callee[h] == fn && site[h] == call_site)) {
            callee[h] = fn;
            site[h] = call_site;
            hits[h]++;
            return;
        }
    }
}

void __cyg_profile_func_exit(void *fn, void *call_site)
{
    (void)fn;
    (void)call_site;
}

void count_reset(void)
{
    size_t i;
    for (i = 0; i < SLOTS; ++i) {
        hits[i] = 0;
    }
}

/* Copies the pairs seen into the caller's arrays; returns how many there are. */
int count_dump(void **fn_out, void **site_out, unsigned long *n_out, int max)
{
    int k = 0;
    size_t i;
    for (i = 0; i < SLOTS && k < max; ++i) {
        if (hits[i] != 0) {
            fn_out[k] = callee[i];
            site_out[k] = site[i];
            n_out[k] = hits[i];
            ++k;
        }
    }
    return k;
}
