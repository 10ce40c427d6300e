/* ef16.h - portable C99 interpreter of an edgeflight .ef16 integer program.
 *
 * Implements docs/bundle-format.md section 4 exactly (bit for bit with export/golden.py):
 * exact int64 accumulation, int32 bias at accumulator scale, one rounding rule for every
 * right shift (round half up: floor((v + 2^(n-1)) / 2^n)), LeakyReLU slope folded into that
 * shift, int16 saturation. No malloc, no floating point, no implementation-defined shifts
 * of negative numbers. The model (weights + layer table) comes from a generated header.
 */
#ifndef EF16_H
#define EF16_H

#include <stdint.h>

#define EF16_MAX_INPUTS 8

enum ef16_op {
    EF16_DENSE = 1, EF16_CONV3D = 2, EF16_MAXPOOL3D = 3, EF16_FLATTEN = 4, EF16_CONCAT = 5,
    EF16_AVGPOOL3D = 6, EF16_ADD = 7, EF16_LUT = 8
};
enum ef16_act { EF16_ACT_NONE = 0, EF16_ACT_RELU = 1, EF16_ACT_LEAKY_RELU = 2, EF16_ACT_CLIP = 3 };

typedef struct {
    int32_t offset;    /* element offset of the value in the arena */
    int32_t size;      /* number of int16 elements */
    int32_t ndim;      /* 1 or 4 */
    int32_t shape[4];  /* per sample, e.g. {C, D, H, W} */
    int32_t frac_bits; /* real = code * 2^-frac_bits */
} ef16_value;

typedef struct {
    int32_t op;                          /* enum ef16_op */
    int32_t n_inputs;
    int32_t inputs[EF16_MAX_INPUTS];     /* value indices */
    int32_t output;                      /* value index */
    const int16_t *weight;               /* dense: [M][K]; conv3d: [M][C][KD][KH][KW] */
    const int32_t *bias;                 /* [M], at accumulator scale */
    int32_t wshape[5];                   /* dense: {M, K, 1, 1, 1}; conv3d: {M, C, KD, KH, KW} */
    int32_t shift;                       /* rounding right shift after the sum */
    int32_t activation;                  /* enum ef16_act */
    int32_t leaky_shift;                 /* slope 2^-leaky_shift on the negative side */
    int32_t clip_min, clip_max;          /* activation clip: bounds as output codes */
    int32_t kernel[3], stride[3], padding[3];
    int32_t pad_end[3];                  /* conv3d: zero padding after the end (= padding if symmetric) */
    int32_t ceil_mode;                   /* maxpool3d */
    int32_t shifts[EF16_MAX_INPUTS];     /* concat: per-input rounding right shift; add: left shifts */
    int32_t multiplier;                  /* avgpool3d: window sum * multiplier, then shift */
    const int16_t *table;                /* lut: table_size entries */
    int32_t table_size, in_shift, index_min;
} ef16_layer;

typedef struct {
    const char *name;
    int32_t n_values;
    const ef16_value *values;
    int32_t n_layers;
    const ef16_layer *layers;
    int32_t n_inputs;
    const int32_t *inputs;   /* value indices, in bundle input order */
    int32_t n_outputs;
    const int32_t *outputs;  /* value indices, in bundle output order */
    int32_t arena_size;      /* int16 elements needed by ef16_run */
} ef16_model;

/* floor((v + 2^(n-1)) / 2^n), n in [0, 62]. */
int64_t ef16_rshift(int64_t v, int32_t n);
/* clamp to [-32768, 32767]. */
int16_t ef16_sat16(int64_t v);
/* Run every layer. The caller stores the inputs at arena + values[inputs[i]].offset first and
 * reads the outputs at arena + values[outputs[i]].offset afterwards. Returns 0, or a negative
 * number for a malformed model (unknown op). */
int ef16_run(const ef16_model *model, int16_t *arena);
/* Pointers into the arena for input / output i. */
int16_t *ef16_input(const ef16_model *model, int16_t *arena, int32_t i);
const int16_t *ef16_output(const ef16_model *model, const int16_t *arena, int32_t i);

#endif /* EF16_H */
