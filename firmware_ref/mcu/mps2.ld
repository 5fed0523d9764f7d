/* mps2.ld: the ARM MPS2 FPGA boards as QEMU models them (mps2-an386 Cortex-M4, mps2-an500 Cortex-M7):
 * code and constants in SSRAM1 at 0 (the board's "flash"), data, heap and stack in SSRAM2/3 at 0x20000000.
 * The lengths are the boards'; a real part's are smaller (the benchmark reports what an image uses). */
MEMORY
{
    FLASH (rx)  : ORIGIN = 0x00000000, LENGTH = 4M
    RAM   (rwx) : ORIGIN = 0x20000000, LENGTH = 4M
}

ENTRY(Reset_Handler)

SECTIONS
{
    .text :
    {
        KEEP(*(.isr_vector))
        *(.text .text.*)
        *(.rodata .rodata.*)
        KEEP(*(.init)) KEEP(*(.fini))
        . = ALIGN(4);
    } > FLASH
    .ARM.exidx : { *(.ARM.exidx* .gnu.linkonce.armexidx.*) } > FLASH
    __etext = .;

    .data : AT (__etext)
    {
        __data_start__ = .;
        *(.data .data.*)
        . = ALIGN(4);
        __data_end__ = .;
    } > RAM

    .bss (NOLOAD) :
    {
        __bss_start__ = .;
        *(.bss .bss.*) *(COMMON)
        . = ALIGN(8);
        __bss_end__ = .;
    } > RAM

    end = .;                                  /* newlib's heap (sbrk) starts here */
    __stack_top__ = ORIGIN(RAM) + LENGTH(RAM);
    __heap_limit = __stack_top__ - 0x10000;   /* 64 KB kept for the stack */
}
