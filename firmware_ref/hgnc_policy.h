/* hgnc_policy: the hypergnc policy on the device, hypernetwork included (C99, no dynamic memory).
 *
 * The weights come from the exporter's `policy.h` (bundle directory on the include path, -I BUNDLE).
 * hgnc_set_embedding() runs every layer's generator and rank-1 heads for a 5-number task embedding
 * [pos, att, vel, brake, safe] and stores the dynamic weights; hgnc_act() is then one plain MLP forward:
 *
 *     W = W0 .* (1 + s q k^T) + s q' k'^T,   b = b0 .* (1 + s q_b k_b) + s q_b' k_b'
 *
 * with the observation normalizer folded into the first layer. The dynamic weights are stored, not the
 * rank-1 vectors: applying the vectors at every step costs a second matrix-vector product per layer (about
 * twice the time of hgnc_act), while the stored matrices fit the 16 KB RAM budget (see README.md).
 */
#ifndef HGNC_POLICY_API_H
#define HGNC_POLICY_API_H

#include "policy.h"

#ifndef HGNC_COMPACT
#define HGNC_COMPACT 0 /* 1: a compact bundle (only its baked embeddings, no generators on the device) */
#endif
#ifndef HGNC_INT8
#define HGNC_INT8 0 /* 1: an int8 bundle (baked embeddings, int8 weights and activations; see README.md) */
#endif

#define HGNC_OK 0
#define HGNC_ERR_EMBEDDING (-1)   /* not finite or outside [0, 1]: the previous weights are kept */
#define HGNC_ERR_NOT_READY (-2)   /* hgnc_act before a successful hgnc_set_embedding */
#define HGNC_ERR_OBSERVATION (-3) /* a non-finite observation: the command is all off */
#define HGNC_ERR_NUMERIC (-4)     /* the generators produced a non-finite weight: the previous weights are kept */
#define HGNC_ERR_OUTPUT (-5)      /* the network's output is not finite (overflow on huge inputs): all off */

#if HGNC_NUM_LAYERS < 2 || HGNC_NUM_LAYERS > 3
#error "hgnc_policy supports 2 or 3 layers (the shipped policies have 3)"
#endif

#if HGNC_NUM_LAYERS == 3
#define HGNC_DYN_WEIGHTS (HGNC_L0_IN * HGNC_L0_OUT + HGNC_L1_IN * HGNC_L1_OUT + HGNC_L2_IN * HGNC_L2_OUT)
#define HGNC_DYN_BIASES (HGNC_L0_OUT + HGNC_L1_OUT + HGNC_L2_OUT)
#else
#define HGNC_DYN_WEIGHTS (HGNC_L0_IN * HGNC_L0_OUT + HGNC_L1_IN * HGNC_L1_OUT)
#define HGNC_DYN_BIASES (HGNC_L0_OUT + HGNC_L1_OUT)
#endif

#if HGNC_INT8
/* An int8 bundle's weights are all in flash: the context is which baked embedding flies. */
typedef struct {
    int which;
    float embedding[HGNC_EMBEDDING_DIM];
    int ready;
} hgnc_ctx_t;
#else
typedef struct {
    float weight[HGNC_DYN_WEIGHTS]; /* per layer, transposed (in x out): the forward is axpy, vectorizable */
    float bias[HGNC_DYN_BIASES];
    float embedding[HGNC_EMBEDDING_DIM];
    int ready;
} hgnc_ctx_t;
#endif

/* Clear the context (not ready until the first hgnc_set_embedding). */
void hgnc_init(hgnc_ctx_t *ctx);

/* Recompute the dynamic weights for embedding e (HGNC_EMBEDDING_DIM values in [0, 1]). */
int hgnc_set_embedding(hgnc_ctx_t *ctx, const float *e);

/* Thruster command (HGNC_NUM_ACTIONS values in [0, 1]; 0/1 for binary thrusters) for one observation. */
int hgnc_act(const hgnc_ctx_t *ctx, const float *obs, float *out);

/* The command before binary thresholding (equal to hgnc_act for continuous thrusters). */
int hgnc_act_raw(const hgnc_ctx_t *ctx, const float *obs, float *out);

#endif /* HGNC_POLICY_API_H */
