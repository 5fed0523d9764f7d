/* Cortex-M benchmark image (no libc I/O; see mcu/semihost.h): run under `qemu-system-arm -icount shift=0`, it
 * prints "key value" lines that benchmarks/firmware_mcu.py turns into JSON:
 *   calib_instructions/calib_ticks   a loop of known length: the SysTick ticks per instruction of this machine
 *   set_embedding_ticks              one hgnc_set_embedding (the bench embedding)
 *   act_ticks, act_calls             hgnc_act over act_calls calls
 *   set_embedding_stack, act_stack   bytes of stack each call used (painted stack, deepest overwritten word)
 *   ctx_bytes                        sizeof(hgnc_ctx_t)
 *   compact, int8                    the bundle variant
 */
#include <stdint.h>

#include "hgnc_policy.h"
#include "semihost.h"

#ifndef HGNC_BENCH_EMBEDDING
#define HGNC_BENCH_EMBEDDING 1.0f, 1.0f, 0.0f, 1.0f, 0.0f /* a list: -DHGNC_BENCH_EMBEDDING=a,b,c,d,e */
#endif
#define ACT_CALLS 64
#define CALIB_LOOPS 100000u
#define PAINT_WORDS 8192u /* 32 KB below the caller's stack pointer */
#define PAINT_GAP 64u     /* words kept free for paint()'s own frame */
#define PAINT 0xA5A5A5A5u

static hgnc_ctx_t ctx;
static float obs[HGNC_OBS_DIM], out[HGNC_NUM_ACTIONS];
volatile float sink;

static void put(const char *key, uint32_t v) {
    char buf[48];
    int n = 0, k = 0;
    char digits[12];
    while (key[n]) {
        buf[n] = key[n];
        ++n;
    }
    buf[n++] = ' ';
    do {
        digits[k++] = (char)('0' + (int)(v % 10u));
        v /= 10u;
    } while (v);
    while (k) buf[n++] = digits[--k];
    buf[n++] = '\n';
    buf[n] = 0;
    sh_write0(buf);
}

static uint32_t *stack_pointer(void) {
    uint32_t *sp;
    __asm__ volatile("mov %0, sp" : "=r"(sp));
    return sp;
}

static __attribute__((noinline)) void paint(uint32_t *top) {
    volatile uint32_t *p;
    for (p = top - PAINT_WORDS; p < top - PAINT_GAP; ++p) *p = PAINT;
}

static __attribute__((noinline)) uint32_t high_water(uint32_t *top) {
    const volatile uint32_t *p = top - PAINT_WORDS;
    while (p < top && *p == PAINT) ++p;
    return (uint32_t)(top - p) * 4u;
}

static __attribute__((noinline)) uint32_t calib_ticks(void) {
    uint32_t n = CALIB_LOOPS, t0 = systick_now();
#if defined(__ARM_ARCH_6M__)
    /* ARMv6-M (M0+): GCC's inline assembly is in divided syntax there, where the 16-bit SUB sets the flags */
    __asm__ volatile("1:\n\tsub %0, #1\n\tbne 1b" : "+r"(n) : : "cc");
#else
    __asm__ volatile("1:\n\tsubs %0, %0, #1\n\tbne 1b" : "+r"(n) : : "cc");
#endif
    return systick_elapsed(t0);
}

int main(void) {
    static const float e[HGNC_EMBEDDING_DIM] = {HGNC_BENCH_EMBEDDING}; /* a compact bundle: one it baked */
    uint32_t s = 12345u, t0, set_ticks, act_ticks, *top;
    int i, k, rc;
    for (i = 0; i < HGNC_OBS_DIM; ++i) {
        s = s * 1103515245u + 12345u;
        obs[i] = (float)((s >> 8) & 0xFFFFu) / 65535.0f - 0.5f;
    }
    hgnc_init(&ctx);
    systick_start();
    put("calib_instructions", 2u * CALIB_LOOPS);
    put("calib_ticks", calib_ticks());

    top = stack_pointer();
    paint(top);
    t0 = systick_now();
    rc = hgnc_set_embedding(&ctx, e);
    set_ticks = systick_elapsed(t0);
    put("set_embedding_stack", high_water(top));
    if (rc != HGNC_OK) {
        sh_write0("set_embedding failed\n");
        return 1;
    }
    put("set_embedding_ticks", set_ticks);

    paint(top);
    t0 = systick_now();
    for (k = 0; k < ACT_CALLS; ++k) {
        obs[k % HGNC_OBS_DIM] += 1e-4f;
        hgnc_act(&ctx, obs, out);
        sink = out[0];
    }
    act_ticks = systick_elapsed(t0);
    put("act_stack", high_water(top));
    put("act_ticks", act_ticks);
    put("act_calls", ACT_CALLS);
    put("ctx_bytes", (uint32_t)sizeof(hgnc_ctx_t));
    put("compact", HGNC_COMPACT);
    put("int8", HGNC_INT8);
    return 0;
}
