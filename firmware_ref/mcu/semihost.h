/* Semihosting and SysTick for the MPS2 images under QEMU, with no libc (the benchmark image). */
#ifndef HGNC_SEMIHOST_H
#define HGNC_SEMIHOST_H

#include <stdint.h>

#define HGNC_SYS_WRITE0 0x04
#define HGNC_SYS_EXIT 0x18
#define HGNC_ADP_APPLICATION_EXIT 0x20026u /* QEMU exits with status 0 */
#define HGNC_ADP_RUNTIME_ERROR 0x20023u    /* status 1 */

static inline void sh_call(uint32_t op, const void *arg) {
    __asm__ volatile("mov r0, %0\n\tmov r1, %1\n\tbkpt 0xab" : : "r"(op), "r"(arg) : "r0", "r1", "memory");
}

static inline void sh_write0(const char *s) { sh_call(HGNC_SYS_WRITE0, s); }

static inline void sh_exit(int ok) {
    sh_call(HGNC_SYS_EXIT, (const void *)(uintptr_t)(ok ? HGNC_ADP_APPLICATION_EXIT : HGNC_ADP_RUNTIME_ERROR));
}

/* SysTick on the processor clock, free-running down-counter over 24 bits. Under `qemu -icount shift=0` every
 * instruction advances the virtual clock by 1 ns, so ticks x (instructions per tick, calibrated) = instructions. */
#define HGNC_SYST_CSR (*(volatile uint32_t *)0xE000E010u)
#define HGNC_SYST_RVR (*(volatile uint32_t *)0xE000E014u)
#define HGNC_SYST_CVR (*(volatile uint32_t *)0xE000E018u)

static inline void systick_start(void) {
    HGNC_SYST_RVR = 0xFFFFFFu;
    HGNC_SYST_CVR = 0u;
    HGNC_SYST_CSR = 5u; /* enable, processor clock, no interrupt */
}

static inline uint32_t systick_now(void) { return HGNC_SYST_CVR; }

static inline uint32_t systick_elapsed(uint32_t start) { return (start - HGNC_SYST_CVR) & 0xFFFFFFu; }

#endif /* HGNC_SEMIHOST_H */
