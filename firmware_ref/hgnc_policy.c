/* hgnc_policy.c: see hgnc_policy.h. Only <math.h> from libc, single precision throughout: on a single-precision
 * FPU (Cortex-M4F) no double-precision routine is linked (tests/export/test_firmware.py checks the ELF). */
#include "hgnc_policy.h"

#include <math.h>

#if !HGNC_HYPER
#error "hgnc_policy needs a hypernetwork bundle (HGNC_HYPER 1); a plain MLP needs no generators"
#endif

#if HGNC_INT8
/* ---- int8 bundle: the arithmetic of hypergnc/runtime/policy_int8.py, step for step ----
 * x_q = clamp(floor(obs * gain + offset + 0.5)) (int16 or int8), per layer acc = sum q_w x_q (int32, exact),
 * y = (float)acc * m + b (two float32 roundings: -std=c99 does not contract them into an fma), a hidden output
 * h_q = #{tanh thresholds < y} - 127 = round(127 tanh(y)) by binary search (no tanh on the device), the last
 * layer's y through the float head. Every multiply-accumulate is an integer one; the float work is 2 operations
 * an input, 2 an output and the head. */
#if HGNC_INPUT_BITS == 16
typedef int16_t hgnc_in_t;
#define HGNC_IN_MAX 32767.0f
#define HGNC_IN_MIN (-32768.0f)
#else
typedef int8_t hgnc_in_t;
#define HGNC_IN_MAX 127.0f
#define HGNC_IN_MIN (-128.0f)
#endif
#define HGNC_MAX_WIDTH 128
typedef char hgnc_check_width[(HGNC_L0_OUT <= HGNC_MAX_WIDTH && HGNC_L1_OUT <= HGNC_MAX_WIDTH) ? 1 : -1];
#if HGNC_NUM_LAYERS != 3
#error "the int8 path is written for 3 layers (the shipped policies)"
#endif

void hgnc_init(hgnc_ctx_t *ctx) {
    int i;
    for (i = 0; i < HGNC_EMBEDDING_DIM; ++i) ctx->embedding[i] = 0.0f;
    ctx->which = 0;
    ctx->ready = 0;
}

int hgnc_set_embedding(hgnc_ctx_t *ctx, const float *e) {
    int k, i;
    for (i = 0; i < HGNC_EMBEDDING_DIM; ++i) {
        if (!isfinite(e[i]) || e[i] < 0.0f || e[i] > 1.0f) return HGNC_ERR_EMBEDDING;
    }
    for (k = 0; k < HGNC_NUM_EMBEDDINGS; ++k) {
        for (i = 0; i < HGNC_EMBEDDING_DIM; ++i) {
            if (fabsf(e[i] - hgnc_embeddings[k * HGNC_EMBEDDING_DIM + i]) > HGNC_EMBEDDING_MATCH) break;
        }
        if (i == HGNC_EMBEDDING_DIM) break;
    }
    if (k == HGNC_NUM_EMBEDDINGS) return HGNC_ERR_EMBEDDING; /* not one of the baked embeddings */
    ctx->which = k;
    for (i = 0; i < HGNC_EMBEDDING_DIM; ++i) ctx->embedding[i] = e[i];
    ctx->ready = 1;
    return HGNC_OK;
}

#if defined(__arm__) && !defined(__ARM_FP)
/* No FPU: a float compare is a libgcc call. IEEE floats order like their bit patterns mapped to sign-magnitude
 * integers (no threshold is +-0 or NaN, and y is finite), so the search compares integers, exactly. */
#include <string.h>
static int32_t ordered(float x) {
    int32_t i;
    memcpy(&i, &x, sizeof i);
    return i < 0 ? (int32_t)(INT32_MIN - i) : i; /* negative: -(magnitude), below every non-negative value */
}
#define HGNC_LESS(a, b) (ordered(a) < ordered(b))
#else
#define HGNC_LESS(a, b) ((a) < (b))
#endif

/* round(127 tanh(y)) as the number of thresholds below y, minus 127 (numpy.searchsorted, side "left") */
static int8_t tanh_q(float y) {
    int lo = 0, hi = HGNC_NUM_THRESHOLDS;
    while (lo < hi) {
        const int mid = (lo + hi) >> 1;
        if (HGNC_LESS(hgnc_tanh_thresholds[mid], y)) {
            lo = mid + 1;
        } else {
            hi = mid;
        }
    }
    return (int8_t)(lo - 127);
}

/* One layer for baked embedding k: y = (float)(W_q x) * m + b, x int8 (or the int16 input, layer 0). */
#define HGNC_QDENSE(NAME, XT)                                                                                    \
    static void NAME(const int8_t *w, const float *m, const float *b, const XT *x, float *y, const int I,       \
                     const int O) {                                                                            \
        int i, o;                                                                                              \
        for (o = 0; o < O; ++o) {                                                                              \
            const int8_t *row = w + o * I;                                                                     \
            int32_t acc = 0;                                                                                   \
            float v;                                                                                           \
            for (i = 0; i < I; ++i) acc += (int32_t)row[i] * (int32_t)x[i];                                    \
            v = (float)acc * m[o];                                                                             \
            y[o] = v + b[o];                                                                                   \
        }                                                                                                      \
    }
HGNC_QDENSE(qdense_in, hgnc_in_t)
HGNC_QDENSE(qdense_h, int8_t)

#if HGNC_OUTPUT_BETA
static float softplusf(float x) { return x > 0.0f ? x + log1pf(expf(-x)) : log1pf(expf(x)); }
#endif

static int forward(const hgnc_ctx_t *ctx, const float *obs, float *out, int threshold) {
    hgnc_in_t x[HGNC_OBS_DIM];
    int8_t h[HGNC_MAX_WIDTH];
    float y[HGNC_MAX_WIDTH];
    int i, o, k;
    if (!ctx->ready) {
        for (i = 0; i < HGNC_NUM_ACTIONS; ++i) out[i] = 0.0f;
        return HGNC_ERR_NOT_READY;
    }
    k = ctx->which;
    for (i = 0; i < HGNC_OBS_DIM; ++i) {
        float t;
        if (!isfinite(obs[i])) {
            for (o = 0; o < HGNC_NUM_ACTIONS; ++o) out[o] = 0.0f;
            return HGNC_ERR_OBSERVATION;
        }
        t = obs[i] * hgnc_input_gain[i];
        t = t + hgnc_input_offset[i];
        t = floorf(t + 0.5f);
        x[i] = (hgnc_in_t)(t > HGNC_IN_MAX ? HGNC_IN_MAX : (t < HGNC_IN_MIN ? HGNC_IN_MIN : t));
    }
    qdense_in(hgnc_l0_qweight + k * HGNC_L0_OUT * HGNC_L0_IN, hgnc_l0_multiplier + k * HGNC_L0_OUT,
              hgnc_l0_bias + k * HGNC_L0_OUT, x, y, HGNC_L0_IN, HGNC_L0_OUT);
    for (o = 0; o < HGNC_L0_OUT; ++o) h[o] = tanh_q(y[o]);
    {
        int8_t h1[HGNC_MAX_WIDTH];
        qdense_h(hgnc_l1_qweight + k * HGNC_L1_OUT * HGNC_L1_IN, hgnc_l1_multiplier + k * HGNC_L1_OUT,
                 hgnc_l1_bias + k * HGNC_L1_OUT, h, y, HGNC_L1_IN, HGNC_L1_OUT);
        for (o = 0; o < HGNC_L1_OUT; ++o) h1[o] = tanh_q(y[o]);
        qdense_h(hgnc_l2_qweight + k * HGNC_L2_OUT * HGNC_L2_IN, hgnc_l2_multiplier + k * HGNC_L2_OUT,
                 hgnc_l2_bias + k * HGNC_L2_OUT, h1, y, HGNC_L2_IN, HGNC_L2_OUT);
    }
#if HGNC_OUTPUT_BETA
    for (i = 0; i < HGNC_NUM_ACTIONS; ++i) {
        const float alpha = softplusf(y[i]) + 1.0f, beta = softplusf(y[HGNC_NUM_ACTIONS + i]) + 1.0f;
        out[i] = alpha / (alpha + beta);
    }
#else
    for (i = 0; i < HGNC_NUM_ACTIONS; ++i) out[i] = y[i] < 0.0f ? 0.0f : (y[i] > 1.0f ? 1.0f : y[i]);
#endif
#if HGNC_BINARY
    if (threshold) {
        for (i = 0; i < HGNC_NUM_ACTIONS; ++i) out[i] = out[i] > HGNC_THRESHOLD ? 1.0f : 0.0f;
    }
#else
    (void)threshold;
#endif
    return HGNC_OK;
}

#else /* the float bundles: full (generators on the device) or compact */

#define HGNC_MAX_GEN 3
#define HGNC_MAX_WIDTH 128 /* widest layer or generator layer */
#if HGNC_L1_HEADS_OUT > HGNC_L0_HEADS_OUT
#define HGNC_MAX_HEADS_01 HGNC_L1_HEADS_OUT
#else
#define HGNC_MAX_HEADS_01 HGNC_L0_HEADS_OUT
#endif
#if HGNC_NUM_LAYERS == 3 && HGNC_L2_HEADS_OUT > HGNC_MAX_HEADS_01
#define HGNC_MAX_HEADS HGNC_L2_HEADS_OUT
#else
#define HGNC_MAX_HEADS HGNC_MAX_HEADS_01
#endif
/* compile-time size checks (a negative array size fails the build) */
typedef char hgnc_check_width[(HGNC_L0_IN <= HGNC_MAX_WIDTH && HGNC_L0_OUT <= HGNC_MAX_WIDTH &&
                               HGNC_L1_OUT <= HGNC_MAX_WIDTH) ? 1 : -1];

#if HGNC_COMPACT
/* A compact bundle: no generators; per baked embedding (HGNC_NUM_EMBEDDINGS of them) the weight heads' rank-1
 * vectors q_ws, k_ws, q_wa, k_wa and the dynamic bias itself (hout = 3 out + 2 in). */
typedef struct {
    int in, out;
    const float *w;
    const float *vectors; /* HGNC_NUM_EMBEDDINGS x hout */
    int hout;
} layer_t;

#define LAYER(L) {HGNC_L##L##_IN, HGNC_L##L##_OUT, hgnc_l##L##_weight, hgnc_l##L##_vectors, HGNC_L##L##_HEADS_OUT}
#else
typedef struct {
    int in, out, ngen;
    const float *w, *b;
    const float *gw[HGNC_MAX_GEN], *gb[HGNC_MAX_GEN];
    int gin[HGNC_MAX_GEN], gout[HGNC_MAX_GEN];
    const float *hw, *hb;
    int hout;
} layer_t;

typedef char hgnc_check_gen_width[HGNC_L0_GEN0_OUT <= HGNC_MAX_WIDTH ? 1 : -1];
#if HGNC_L0_GEN_LAYERS > HGNC_MAX_GEN || HGNC_L1_GEN_LAYERS > HGNC_MAX_GEN
#error "at most 3 generator layers"
#endif
/* Every layer has the same generator depth (the exporter writes one per layer, same config). */
#if HGNC_L1_GEN_LAYERS != HGNC_L0_GEN_LAYERS
#error "layers with different generator depths are not supported"
#endif

#if HGNC_L0_GEN_LAYERS == 2
#define GENS(L) {hgnc_l##L##_gen0_weight, hgnc_l##L##_gen1_weight, 0}, {hgnc_l##L##_gen0_bias, hgnc_l##L##_gen1_bias, 0}, \
                {HGNC_L##L##_GEN0_IN, HGNC_L##L##_GEN1_IN, 0}, {HGNC_L##L##_GEN0_OUT, HGNC_L##L##_GEN1_OUT, 0}
#elif HGNC_L0_GEN_LAYERS == 1
#define GENS(L) {hgnc_l##L##_gen0_weight, 0, 0}, {hgnc_l##L##_gen0_bias, 0, 0}, {HGNC_L##L##_GEN0_IN, 0, 0}, \
                {HGNC_L##L##_GEN0_OUT, 0, 0}
#else
#define GENS(L) {hgnc_l##L##_gen0_weight, hgnc_l##L##_gen1_weight, hgnc_l##L##_gen2_weight}, \
                {hgnc_l##L##_gen0_bias, hgnc_l##L##_gen1_bias, hgnc_l##L##_gen2_bias}, \
                {HGNC_L##L##_GEN0_IN, HGNC_L##L##_GEN1_IN, HGNC_L##L##_GEN2_IN}, \
                {HGNC_L##L##_GEN0_OUT, HGNC_L##L##_GEN1_OUT, HGNC_L##L##_GEN2_OUT}
#endif
#define LAYER(L) {HGNC_L##L##_IN, HGNC_L##L##_OUT, HGNC_L##L##_GEN_LAYERS, hgnc_l##L##_weight, hgnc_l##L##_bias, \
                  GENS(L), hgnc_l##L##_heads_weight, hgnc_l##L##_heads_bias, HGNC_L##L##_HEADS_OUT}
#endif

static const layer_t LAYERS[HGNC_NUM_LAYERS] = {
    LAYER(0), LAYER(1),
#if HGNC_NUM_LAYERS == 3
    LAYER(2),
#endif
};

/* tanh through one expf: about 2x faster than glibc's tanhf, absolute error < 1e-7 (x large: 1 - 0 = 1) */
static float tanh_f(float x) { return 1.0f - 2.0f / (expf(2.0f * x) + 1.0f); }

#if !HGNC_COMPACT
static float gen_act(float x) {
#if HGNC_GEN_ACTIVATION == 1
    return tanh_f(x);
#elif HGNC_GEN_ACTIVATION == 2
    return x > 0.0f ? x : expm1f(x);
#elif HGNC_GEN_ACTIVATION == 3
    return x > 0.0f ? x : 0.0f;
#else
    return x;
#endif
}
#endif

void hgnc_init(hgnc_ctx_t *ctx) {
    int i;
    for (i = 0; i < HGNC_DYN_WEIGHTS; ++i) ctx->weight[i] = 0.0f;
    for (i = 0; i < HGNC_DYN_BIASES; ++i) ctx->bias[i] = 0.0f;
    for (i = 0; i < HGNC_EMBEDDING_DIM; ++i) ctx->embedding[i] = 0.0f;
    ctx->ready = 0;
}

#if HGNC_COMPACT
/* The baked embedding equal to e (within HGNC_EMBEDDING_MATCH per number), or -1. */
static int find_embedding(const float *e) {
    int k, i;
    for (k = 0; k < HGNC_NUM_EMBEDDINGS; ++k) {
        for (i = 0; i < HGNC_EMBEDDING_DIM; ++i) {
            if (fabsf(e[i] - hgnc_embeddings[k * HGNC_EMBEDDING_DIM + i]) > HGNC_EMBEDDING_MATCH) break;
        }
        if (i == HGNC_EMBEDDING_DIM) return k;
    }
    return -1;
}

static const float *head_vectors(const layer_t *L, int k, float *heads) {
    (void)heads;
    return L->vectors + k * L->hout;
}
#else
/* The eight rank-1 vectors of one layer (q_ws, k_ws, q_wa, k_wa, q_bs, k_bs, q_ba, k_ba) into `heads`. */
static const float *head_vectors(const layer_t *L, const float *e, float *heads) {
    float h[2][HGNC_MAX_WIDTH];
    int cur = 0, j, o, i, n = HGNC_EMBEDDING_DIM;
    for (i = 0; i < n; ++i) h[0][i] = e[i];
    for (j = 0; j < L->ngen; ++j) {
        const float *w = L->gw[j], *b = L->gb[j];
        const int gin = L->gin[j];
        for (o = 0; o < L->gout[j]; ++o) {
            const float *row = w + o * gin;
            float acc = b[o];
            for (i = 0; i < gin; ++i) acc += row[i] * h[cur][i];
            h[1 - cur][o] = gen_act(acc);
        }
        cur = 1 - cur;
        n = L->gout[j];
    }
    for (o = 0; o < L->hout; ++o) {
        const float *row = L->hw + o * n;
        float acc = L->hb[o];
        for (i = 0; i < n; ++i) acc += row[i] * h[cur][i];
        heads[o] = acc;
    }
    return heads;
}
#endif

int hgnc_set_embedding(hgnc_ctx_t *ctx, const float *e) {
    /* Pass 1 checks the embedding and every generated vector before any weight is written, so a refused
     * embedding keeps the previous weights; pass 2 recomputes one layer at a time and writes it (1 KB of stack
     * for one layer's vectors instead of all three: set_embedding is rare, RAM is not). */
    float heads[HGNC_MAX_HEADS];
    int l, i, o, pass, woff = 0, boff = 0;
    const float s = HGNC_HEAD_SCALE;
#if HGNC_COMPACT
    int which;
#endif
    for (i = 0; i < HGNC_EMBEDDING_DIM; ++i) {
        if (!isfinite(e[i]) || e[i] < 0.0f || e[i] > 1.0f) return HGNC_ERR_EMBEDDING;
    }
#if HGNC_COMPACT
    which = find_embedding(e);
    if (which < 0) return HGNC_ERR_EMBEDDING; /* not one of the baked embeddings */
#define HGNC_HEADS_ARG which
#else
#define HGNC_HEADS_ARG e
#endif
    for (pass = 0; pass < 2; ++pass) {
        for (l = 0; l < HGNC_NUM_LAYERS; ++l) {
            const layer_t *L = &LAYERS[l];
            const int O = L->out, I = L->in;
            const float *q_ws = head_vectors(L, HGNC_HEADS_ARG, heads), *k_ws = q_ws + O, *q_wa = k_ws + I;
            const float *k_wa = q_wa + O;
#if HGNC_COMPACT
            const float *b_dyn = k_wa + I;
#else
            const float *q_bs = k_wa + I, *k_bs = q_bs + O, *q_ba = k_bs + 1, *k_ba = q_ba + O;
#endif
            if (pass == 0) {
                for (i = 0; i < L->hout; ++i) {
                    if (!isfinite(q_ws[i])) return HGNC_ERR_NUMERIC;
                }
                continue;
            }
            for (o = 0; o < O; ++o) {
                const float *w0 = L->w + o * I;
                const float sq = s * q_ws[o], sa = s * q_wa[o];
                float folded = 0.0f, folded_err = 0.0f; /* first layer: W_dyn * mean / (std + eps), compensated */
                for (i = 0; i < I; ++i) {
                    /* W (1 + s q k) + s q' k' as two fused multiply-adds (one instruction each on the FPU):
                     * W + W (s q k) does not round 1 + s q k, which loses the bits of a small s q k */
                    float w = fmaf(sa, k_wa[i], fmaf(w0[i], sq * k_ws[i], w0[i]));
                    if (l == 0) {
                        w /= hgnc_norm_std[i] + HGNC_NORM_EPS;
                        /* the folded bias cancels (b - sum w mean): the product's rounding error, exact through
                         * fmaf, and the sum's (Fast2Sum ordering is not known: Knuth's TwoSum) are carried */
                        {
                            const float p = w * hgnc_norm_mean[i], pe = fmaf(w, hgnc_norm_mean[i], -p);
                            const float t = folded + p, bp = t - folded;
                            folded_err += ((folded - (t - bp)) + (p - bp)) + pe;
                            folded = t;
                        }
                    }
                    ctx->weight[woff + i * O + o] = w;
                }
#if HGNC_COMPACT
                ctx->bias[boff + o] = b_dyn[o] - folded - folded_err;
#else
                ctx->bias[boff + o] = fmaf(s * q_ba[o], k_ba[0], fmaf(L->b[o], s * q_bs[o] * k_bs[0], L->b[o]))
                                      - folded - folded_err;
#endif
            }
            woff += I * O;
            boff += O;
        }
    }
#undef HGNC_HEADS_ARG
    for (i = 0; i < HGNC_EMBEDDING_DIM; ++i) ctx->embedding[i] = e[i];
    ctx->ready = 1;
    return HGNC_OK;
}

static float act_f(float x) {
#if HGNC_ACTIVATION == 1
    return tanh_f(x);
#elif HGNC_ACTIVATION == 2
    return x > 0.0f ? x : expm1f(x);
#elif HGNC_ACTIVATION == 3
    return x > 0.0f ? x : 0.0f;
#else
    return x;
#endif
}

#if HGNC_OUTPUT_BETA
static float softplusf(float x) { return x > 0.0f ? x + log1pf(expf(-x)) : log1pf(expf(x)); }
#endif

static inline void dense(const float *w, const float *bias, const float *x, float *y, const int I, const int O,
                         const int hidden) {
    int i, o;
    for (o = 0; o < O; ++o) y[o] = bias[o];
    for (i = 0; i < I; ++i) {
        const float xi = x[i];
        const float *row = w + i * O;
        for (o = 0; o < O; ++o) y[o] += row[o] * xi;
    }
    if (hidden) {
        for (o = 0; o < O; ++o) y[o] = act_f(y[o]);
    }
}

static int forward(const hgnc_ctx_t *ctx, const float *obs, float *out, int threshold) {
    float a[HGNC_MAX_WIDTH], b[HGNC_MAX_WIDTH];
    float *x = a, *y = b;
    const float *w = ctx->weight, *bias = ctx->bias;
    int i, o;
    if (!ctx->ready) {
        for (i = 0; i < HGNC_NUM_ACTIONS; ++i) out[i] = 0.0f;
        return HGNC_ERR_NOT_READY;
    }
    for (i = 0; i < HGNC_OBS_DIM; ++i) {
        if (!isfinite(obs[i])) {
            for (o = 0; o < HGNC_NUM_ACTIONS; ++o) out[o] = 0.0f;
            return HGNC_ERR_OBSERVATION;
        }
        x[i] = obs[i];
    }
    /* One call per layer with the sizes as compile-time constants: the compiler unrolls and vectorizes the
     * axpy loops at -O2 (a loop over a runtime layer table does not vectorize under GCC's -O2 cost model). */
    dense(w, bias, x, y, HGNC_L0_IN, HGNC_L0_OUT, 1);
    w += HGNC_L0_IN * HGNC_L0_OUT;
    bias += HGNC_L0_OUT;
#if HGNC_NUM_LAYERS == 3
    dense(w, bias, y, x, HGNC_L1_IN, HGNC_L1_OUT, 1);
    w += HGNC_L1_IN * HGNC_L1_OUT;
    bias += HGNC_L1_OUT;
    dense(w, bias, x, y, HGNC_L2_IN, HGNC_L2_OUT, 0);
    x = y; /* the output layer's values */
#else
    dense(w, bias, y, x, HGNC_L1_IN, HGNC_L1_OUT, 0);
#endif
    /* Finite inputs can still overflow (|obs| ~ 1e38): never hand a NaN to the thrusters. */
    for (i = 0; i < HGNC_OUT_DIM; ++i) {
        if (!isfinite(x[i])) {
            for (o = 0; o < HGNC_NUM_ACTIONS; ++o) out[o] = 0.0f;
            return HGNC_ERR_OUTPUT;
        }
    }
#if HGNC_OUTPUT_BETA
    for (i = 0; i < HGNC_NUM_ACTIONS; ++i) {
        const float alpha = softplusf(x[i]) + 1.0f, beta = softplusf(x[HGNC_NUM_ACTIONS + i]) + 1.0f;
        out[i] = alpha / (alpha + beta);
    }
#else
    for (i = 0; i < HGNC_NUM_ACTIONS; ++i) out[i] = x[i] < 0.0f ? 0.0f : (x[i] > 1.0f ? 1.0f : x[i]);
#endif
#if HGNC_BINARY
    if (threshold) {
        for (i = 0; i < HGNC_NUM_ACTIONS; ++i) out[i] = out[i] > HGNC_THRESHOLD ? 1.0f : 0.0f;
    }
#else
    (void)threshold;
#endif
    return HGNC_OK;
}

#endif /* HGNC_INT8 */

int hgnc_act(const hgnc_ctx_t *ctx, const float *obs, float *out) { return forward(ctx, obs, out, 1); }

int hgnc_act_raw(const hgnc_ctx_t *ctx, const float *obs, float *out) { return forward(ctx, obs, out, 0); }
