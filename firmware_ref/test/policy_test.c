/* Test driver, host and Cortex-M (QEMU, semihosting): reads commands from stdin, prints results (used by
 * tests/export/test_firmware.py). Floats are float32 bit patterns in hex (test/hexio.h).
 *   E e0 .. e4          -> "E rc"
 *   O o0 .. o(N-1)      -> "A rc a0 .. a7" and "R rc r0 .. r7" (before binary thresholding)
 *   I                   -> "I obs_dim actions binary beta ctx_bytes compact int8"
 */
#include <stdio.h>

#include "hexio.h"
#include "hgnc_policy.h"

static hgnc_ctx_t ctx;

static void put_floats(const float *v, int n) {
    char buf[16];
    int i;
    for (i = 0; i < n; ++i) hexio_put_float(v[i], buf);
    fputc('\n', stdout);
}

int main(void) {
    static char line[16384];
    float e[HGNC_EMBEDDING_DIM], obs[HGNC_OBS_DIM], out[HGNC_NUM_ACTIONS];
    hgnc_init(&ctx);
    while (fgets(line, sizeof line, stdin)) {
        if (line[0] == 'E') {
            if (hexio_read_floats(line + 1, e, HGNC_EMBEDDING_DIM) != HGNC_EMBEDDING_DIM) return 2;
            fputs("E", stdout);
            hexio_put_int(hgnc_set_embedding(&ctx, e));
            fputc('\n', stdout);
        } else if (line[0] == 'O') {
            if (hexio_read_floats(line + 1, obs, HGNC_OBS_DIM) != HGNC_OBS_DIM) return 2;
            fputs("A", stdout);
            hexio_put_int(hgnc_act(&ctx, obs, out));
            put_floats(out, HGNC_NUM_ACTIONS);
            fputs("R", stdout);
            hexio_put_int(hgnc_act_raw(&ctx, obs, out));
            put_floats(out, HGNC_NUM_ACTIONS);
        } else if (line[0] == 'I') {
            fputs("I", stdout);
            hexio_put_int(HGNC_OBS_DIM);
            hexio_put_int(HGNC_NUM_ACTIONS);
            hexio_put_int(HGNC_BINARY);
            hexio_put_int(HGNC_OUTPUT_BETA);
            hexio_put_int((long)sizeof(hgnc_ctx_t));
            hexio_put_int(HGNC_COMPACT);
            hexio_put_int(HGNC_INT8);
            fputc('\n', stdout);
        }
    }
    return 0;
}
