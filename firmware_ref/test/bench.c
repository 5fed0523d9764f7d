/* make bench: hgnc_act and hgnc_set_embedding time on this CPU, and the context size. */
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <time.h>

#include "hgnc_policy.h"

static hgnc_ctx_t ctx;
volatile float sink;

static double now_s(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + ts.tv_nsec * 1e-9;
}

int main(void) {
    float obs[HGNC_OBS_DIM], out[HGNC_NUM_ACTIONS], e[HGNC_EMBEDDING_DIM] = {0.9f, 0.9f, 0.0f, 0.9f, 0.0f};
    unsigned s = 12345u;
    int i, k, rep;
    const int n_act = 200000, n_emb = 2000;
    double best_act = 1e9, best_emb = 1e9;
    for (i = 0; i < HGNC_OBS_DIM; ++i) {
        s = s * 1103515245u + 12345u;
        obs[i] = ((s >> 8) & 0xFFFF) / 65535.0f - 0.5f;
    }
    hgnc_init(&ctx);
    if (hgnc_set_embedding(&ctx, e) != HGNC_OK) return 1;
    for (rep = 0; rep < 5; ++rep) {
        double t0 = now_s();
        for (k = 0; k < n_act; ++k) {
            obs[k % HGNC_OBS_DIM] += 1e-7f;
            hgnc_act(&ctx, obs, out);
            sink = out[0];
        }
        double dt = (now_s() - t0) / n_act;
        if (dt < best_act) best_act = dt;
        t0 = now_s();
        for (k = 0; k < n_emb; ++k) {
            e[2] = (k & 1) ? 0.5f : 0.4f;
            hgnc_set_embedding(&ctx, e);
        }
        dt = (now_s() - t0) / n_emb;
        if (dt < best_emb) best_emb = dt;
    }
    printf("{\"act_us\": %.4f, \"set_embedding_us\": %.2f, \"ctx_bytes\": %u, \"obs_dim\": %d, \"actions\": %d}\n",
           best_act * 1e6, best_emb * 1e6, (unsigned)sizeof(hgnc_ctx_t), HGNC_OBS_DIM, HGNC_NUM_ACTIONS);
    return 0;
}
