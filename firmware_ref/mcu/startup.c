/* Minimal Cortex-M startup for the MPS2 boards under QEMU: vector table, .data copy, .bss clear, FPU on,
 * newlib's semihosting handles (stdin/stdout through QEMU), main, exit with main's status. No CMSIS, no vendor
 * files. With HGNC_BARE (the benchmark image) no libc: exit through semihosting directly. */
#include <stdint.h>

#include "semihost.h"

extern uint32_t __etext, __data_start__, __data_end__, __bss_start__, __bss_end__, __stack_top__;
extern int main(void);
#ifndef HGNC_BARE
#include <stdlib.h>
extern void initialise_monitor_handles(void);
#endif

void Reset_Handler(void);
void Fault_Handler(void);

#ifdef HGNC_BARE
/* libm reports range errors through errno: one int here, not newlib's 1 KB reentrancy structure in flash and RAM */
int *__errno(void);
int *__errno(void) {
    static int err;
    return &err;
}
#endif

void Reset_Handler(void) {
    /* volatile: the compiler would otherwise turn these loops into memcpy/memset calls (300 bytes of flash) */
    volatile uint32_t *src = &__etext, *dst = &__data_start__;
    while (dst < &__data_end__) *dst++ = *src++;
    for (dst = &__bss_start__; dst < &__bss_end__;) *dst++ = 0u;
#if defined(__ARM_FP)
    /* CPACR: full access to CP10/CP11, the FPU, before any floating-point instruction runs */
    *(volatile uint32_t *)0xE000ED88u |= 0xFu << 20;
    __asm__ volatile("dsb\n\tisb" ::: "memory");
#endif
#ifdef HGNC_BARE
    sh_exit(main() == 0);
#else
    initialise_monitor_handles();
    exit(main());
#endif
}

/* Any fault or stray interrupt: report it through semihosting (SYS_EXIT, RunTimeError) so QEMU stops with an error
 * instead of spinning. */
void Fault_Handler(void) {
    sh_write0("hgnc: fault\n");
    sh_exit(0);
    for (;;) {
    }
}

typedef void (*vector_t)(void);
__attribute__((section(".isr_vector"), used)) static const vector_t vectors[16] = {
    (vector_t)(uintptr_t)&__stack_top__, Reset_Handler, Fault_Handler, Fault_Handler, Fault_Handler,
    Fault_Handler, Fault_Handler, 0, 0, 0, 0, Fault_Handler, Fault_Handler, 0, Fault_Handler, Fault_Handler,
};
