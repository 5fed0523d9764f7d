/* Line I/O for the test drivers without printf/scanf: float32 values travel as their 8 hex digits (exact both
 * ways), so a Cortex-M image links no floating-point formatting (newlib's printf would pull in double-precision
 * routines and hide whether the policy needs them). Header-only, for the drivers. */
#ifndef HGNC_HEXIO_H
#define HGNC_HEXIO_H

#include <stdint.h>
#include <stdio.h>
#include <string.h>

static int hexio_digit(char c) {
    if (c >= '0' && c <= '9') return c - '0';
    if (c >= 'a' && c <= 'f') return c - 'a' + 10;
    if (c >= 'A' && c <= 'F') return c - 'A' + 10;
    return -1;
}

/* Parse up to n hex float32 bit patterns from p; returns how many were read. */
static int hexio_read_floats(const char *p, float *out, int n) {
    int k;
    for (k = 0; k < n; ++k) {
        uint32_t bits = 0;
        int d, digits = 0;
        while (*p == ' ' || *p == '\t') ++p;
        while ((d = hexio_digit(*p)) >= 0) {
            bits = (bits << 4) | (uint32_t)d;
            ++p;
            ++digits;
        }
        if (digits == 0 || digits > 8) return k;
        memcpy(&out[k], &bits, sizeof bits);
    }
    return n;
}

static void hexio_put_float(float x, char *buf) {
    static const char HEX[] = "0123456789abcdef";
    uint32_t bits;
    int i;
    memcpy(&bits, &x, sizeof bits);
    buf[0] = ' ';
    for (i = 0; i < 8; ++i) buf[1 + i] = HEX[(bits >> (28 - 4 * i)) & 0xFu];
    buf[9] = 0;
    fputs(buf, stdout);
}

static void hexio_put_int(long v) {
    char buf[24];
    int n = 0, neg = v < 0;
    unsigned long u = neg ? 0ul - (unsigned long)v : (unsigned long)v;
    do {
        buf[n++] = (char)('0' + (int)(u % 10u));
        u /= 10u;
    } while (u);
    fputc(' ', stdout);
    if (neg) fputc('-', stdout);
    while (n) fputc(buf[--n], stdout);
}

#endif /* HGNC_HEXIO_H */
