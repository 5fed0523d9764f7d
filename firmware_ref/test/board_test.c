/* Host test driver for thruster_board (used by tests/test_firmware.py).
 *   F now_ms id hex     -> "F rc state o0 .. o7"   (id with the 0x80000000 bit: an extended-id frame)
 *   T now_ms            -> "T state o0 .. o7"
 *   S                   -> "S hex" (status frame)
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "thruster_board.h"

static uint32_t clock_ms;
static float last_set[HGNC_NUM_OUTPUTS];
static unsigned set_calls;

static void set_outputs(const float duty[HGNC_NUM_OUTPUTS], void *user) {
    int i;
    (void)user;
    for (i = 0; i < HGNC_NUM_OUTPUTS; ++i) last_set[i] = duty[i];
    set_calls++;
}

static uint32_t now_ms(void *user) {
    (void)user;
    return clock_ms;
}

static void print_outputs(void) {
    int i;
    for (i = 0; i < HGNC_NUM_OUTPUTS; ++i) printf(" %.9g", (double)last_set[i]);
    printf("\n");
}

int main(void) {
    static char line[4096];
    hgnc_board_t b;
    hgnc_board_hal_t hal = {set_outputs, now_ms, 0};
    hgnc_board_init(&b, &hal);
    while (fgets(line, sizeof line, stdin)) {
        if (line[0] == 'F') {
            unsigned long t, id;
            char hex[64] = {0};
            uint8_t data[32];
            int n = 0, rc;
            if (sscanf(line + 1, "%lu %lx %63s", &t, &id, hex) < 2) return 2;
            if (strcmp(hex, "-") == 0) hex[0] = 0;
            while (hex[2 * n] && hex[2 * n + 1] && n < 32) {
                unsigned v;
                if (sscanf(hex + 2 * n, "%2x", &v) != 1) return 2;
                data[n++] = (uint8_t)v;
            }
            clock_ms = (uint32_t)t;
            rc = hgnc_board_on_frame(&b, (uint32_t)id, data, (uint8_t)n);
            printf("F %d %u", rc, b.state);
            print_outputs();
        } else if (line[0] == 'T') {
            unsigned long t;
            if (sscanf(line + 1, "%lu", &t) != 1) return 2;
            clock_ms = (uint32_t)t;
            hgnc_board_tick(&b);
            printf("T %u", b.state);
            print_outputs();
        } else if (line[0] == 'S') {
            uint8_t out[8];
            int i;
            hgnc_board_status_frame(&b, out);
            printf("S ");
            for (i = 0; i < 8; ++i) printf("%02x", out[i]);
            printf("\n");
        }
    }
    return 0;
}
