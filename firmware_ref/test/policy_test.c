/* Host test driver: reads commands from stdin, prints results (used by tests/test_firmware.py).
 *   E e0 .. e4          -> "E rc"
 *   O o0 .. o(N-1)      -> "A rc a0 .. a7" and "R rc r0 .. r7" (before binary thresholding)
 *   I                   -> "I obs_dim actions binary beta ctx_bytes"
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "hgnc_policy.h"

static hgnc_ctx_t ctx;

static int read_floats(char *p, float *out, int n) {
    int i;
    for (i = 0; i < n; ++i) {
        char *end;
        out[i] = strtof(p, &end);
        if (end == p) return i;
        p = end;
    }
    return n;
}

int main(void) {
    static char line[65536];
    float e[HGNC_EMBEDDING_DIM], obs[HGNC_OBS_DIM], out[HGNC_NUM_ACTIONS];
    int i, rc;
    hgnc_init(&ctx);
    while (fgets(line, sizeof line, stdin)) {
        if (line[0] == 'E') {
            if (read_floats(line + 1, e, HGNC_EMBEDDING_DIM) != HGNC_EMBEDDING_DIM) return 2;
            printf("E %d\n", hgnc_set_embedding(&ctx, e));
        } else if (line[0] == 'O') {
            if (read_floats(line + 1, obs, HGNC_OBS_DIM) != HGNC_OBS_DIM) return 2;
            rc = hgnc_act(&ctx, obs, out);
            printf("A %d", rc);
            for (i = 0; i < HGNC_NUM_ACTIONS; ++i) printf(" %.9g", out[i]);
            rc = hgnc_act_raw(&ctx, obs, out);
            printf("\nR %d", rc);
            for (i = 0; i < HGNC_NUM_ACTIONS; ++i) printf(" %.9g", out[i]);
            printf("\n");
        } else if (line[0] == 'I') {
            printf("I %d %d %d %d %u\n", HGNC_OBS_DIM, HGNC_NUM_ACTIONS, HGNC_BINARY, HGNC_OUTPUT_BETA,
                   (unsigned)sizeof(hgnc_ctx_t));
        }
    }
    return 0;
}
