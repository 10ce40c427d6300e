/* ef16.c - see ef16.h. Portable C99; the arithmetic of docs/bundle-format.md section 4. */
#include "ef16.h"

int64_t ef16_rshift(int64_t v, int32_t n)
{
    if (n <= 0) {
        return v;
    }
    v += (int64_t)1 << (n - 1);
    /* floor division by 2^n; for v < 0 avoid the implementation-defined >> of negatives:
     * floor(v / 2^n) = -(((-v) - 1) / 2^n) - 1 with a shift of a non-negative number. */
    if (v >= 0) {
        return v >> n;
    }
    return -((-(v + 1)) >> n) - 1;
}

int16_t ef16_sat16(int64_t v)
{
    if (v > 32767) {
        return (int16_t)32767;
    }
    if (v < -32768) {
        return (int16_t)-32768;
    }
    return (int16_t)v;
}

static int16_t post(int64_t acc, const ef16_layer *l)
{
    int64_t t;
    if (l->activation == EF16_ACT_CLIP) {
        t = ef16_rshift(acc, l->shift);
        return (int16_t)(t < l->clip_min ? l->clip_min : (t > l->clip_max ? l->clip_max : t));
    }
    if (l->activation == EF16_ACT_LEAKY_RELU && acc < 0) {
        t = ef16_rshift(acc, l->shift + l->leaky_shift);
    } else {
        t = ef16_rshift(acc, l->shift);
        if (l->activation == EF16_ACT_RELU && t < 0) {
            t = 0;
        }
    }
    return ef16_sat16(t);
}

static void dense(const ef16_layer *l, const int16_t *x, int16_t *y)
{
    const int32_t m_n = l->wshape[0], k_n = l->wshape[1];
    int32_t m, k;
    for (m = 0; m < m_n; ++m) {
        const int16_t *w = l->weight + (int64_t)m * k_n;
        int64_t acc = l->bias[m];
        for (k = 0; k < k_n; ++k) {
            acc += (int64_t)w[k] * (int64_t)x[k];
        }
        y[m] = post(acc, l);
    }
}

static int32_t conv_out(int32_t n, int32_t k, int32_t s, int32_t p, int32_t q)
{
    return (n + p + q - k) / s + 1; /* n + p + q - k >= 0 for valid bundles: truncation = floor */
}

/* Taps [*lo, *hi) of a kernel of k taps whose first tap reads input index `first` of n: the
 * ones inside the input (zero padding outside contributes nothing). */
static void tap_range(int32_t first, int32_t k, int32_t n, int32_t *lo, int32_t *hi)
{
    *lo = first < 0 ? -first : 0;
    *hi = first + k > n ? n - first : k;
}

static void conv3d(const ef16_layer *l, const ef16_value *vi, const int16_t *x, int16_t *y)
{
    const int32_t M = l->wshape[0], C = l->wshape[1], KD = l->wshape[2], KH = l->wshape[3], KW = l->wshape[4];
    const int32_t D = vi->shape[1], H = vi->shape[2], W = vi->shape[3];
    const int32_t OD = conv_out(D, KD, l->stride[0], l->padding[0], l->pad_end[0]);
    const int32_t OH = conv_out(H, KH, l->stride[1], l->padding[1], l->pad_end[1]);
    const int32_t OW = conv_out(W, KW, l->stride[2], l->padding[2], l->pad_end[2]);
    const int64_t plane = (int64_t)D * H * W, taps = (int64_t)KD * KH * KW;
    int32_t m, od, oh, ow, c, i, j, q;
    /* Same sums as the definition (bias + every in-range tap, exact in int64, so the order of
     * the additions does not matter), with the padding bounds of each output position computed
     * once instead of tested per tap, and the innermost loop running along contiguous rows. */
    if (taps == 1 && l->padding[0] == 0 && l->padding[1] == 0 && l->padding[2] == 0 && l->pad_end[0] == 0
        && l->pad_end[1] == 0 && l->pad_end[2] == 0) {
        /* 1x1x1 kernel without padding: every tap is in range, one sum over the channels */
        for (m = 0; m < M; ++m) {
            const int16_t *wm = l->weight + (int64_t)m * C;
            int16_t *ym = y + (int64_t)m * OD * OH * OW;
            for (od = 0; od < OD; ++od) {
                for (oh = 0; oh < OH; ++oh) {
                    for (ow = 0; ow < OW; ++ow) {
                        const int16_t *xs = x + ((int64_t)od * l->stride[0] * H + (int64_t)oh * l->stride[1]) * W
                                            + (int64_t)ow * l->stride[2];
                        int64_t acc = l->bias[m];
                        for (c = 0; c < C; ++c) {
                            acc += (int64_t)wm[c] * (int64_t)xs[c * plane];
                        }
                        ym[((int64_t)od * OH + oh) * OW + ow] = post(acc, l);
                    }
                }
            }
        }
        return;
    }
    for (m = 0; m < M; ++m) {
        const int16_t *wm = l->weight + (int64_t)m * C * taps;
        for (od = 0; od < OD; ++od) {
            int32_t i_lo, i_hi;
            const int32_t d0 = od * l->stride[0] - l->padding[0];
            tap_range(d0, KD, D, &i_lo, &i_hi);
            for (oh = 0; oh < OH; ++oh) {
                int32_t j_lo, j_hi;
                const int32_t h0 = oh * l->stride[1] - l->padding[1];
                tap_range(h0, KH, H, &j_lo, &j_hi);
                for (ow = 0; ow < OW; ++ow) {
                    int32_t q_lo, q_hi;
                    const int32_t w0 = ow * l->stride[2] - l->padding[2];
                    int64_t acc = l->bias[m];
                    tap_range(w0, KW, W, &q_lo, &q_hi);
                    for (c = 0; c < C; ++c) {
                        const int16_t *wc = wm + (int64_t)c * taps;
                        const int16_t *xc = x + (int64_t)c * plane;
                        for (i = i_lo; i < i_hi; ++i) {
                            for (j = j_lo; j < j_hi; ++j) {
                                const int16_t *wr = wc + ((int64_t)i * KH + j) * KW;
                                const int16_t *xr = xc + ((int64_t)(d0 + i) * H + (h0 + j)) * W + w0;
                                for (q = q_lo; q < q_hi; ++q) {
                                    acc += (int64_t)wr[q] * (int64_t)xr[q];
                                }
                            }
                        }
                    }
                    y[(((int64_t)m * OD + od) * OH + oh) * OW + ow] = post(acc, l);
                }
            }
        }
    }
}

static void maxpool3d(const ef16_layer *l, const ef16_value *vi, const ef16_value *vo, const int16_t *x, int16_t *y)
{
    const int32_t C = vi->shape[0], D = vi->shape[1], H = vi->shape[2], W = vi->shape[3];
    const int32_t OD = vo->shape[1], OH = vo->shape[2], OW = vo->shape[3];
    int32_t c, od, oh, ow, i, j, q;
    for (c = 0; c < C; ++c) {
        for (od = 0; od < OD; ++od) {
            for (oh = 0; oh < OH; ++oh) {
                for (ow = 0; ow < OW; ++ow) {
                    int32_t best = -32768;
                    for (i = 0; i < l->kernel[0]; ++i) {
                        const int32_t d = od * l->stride[0] + i;
                        if (d >= D) {
                            break; /* ceil mode: the window runs past the edge */
                        }
                        for (j = 0; j < l->kernel[1]; ++j) {
                            const int32_t h = oh * l->stride[1] + j;
                            if (h >= H) {
                                break;
                            }
                            for (q = 0; q < l->kernel[2]; ++q) {
                                const int32_t w = ow * l->stride[2] + q;
                                int32_t v;
                                if (w >= W) {
                                    break;
                                }
                                v = x[(((int64_t)c * D + d) * H + h) * W + w];
                                if (v > best) {
                                    best = v;
                                }
                            }
                        }
                    }
                    y[(((int64_t)c * OD + od) * OH + oh) * OW + ow] = (int16_t)best;
                }
            }
        }
    }
}

static void avgpool3d(const ef16_layer *l, const ef16_value *vi, const ef16_value *vo, const int16_t *x, int16_t *y)
{
    const int32_t C = vi->shape[0], D = vi->shape[1], H = vi->shape[2], W = vi->shape[3];
    const int32_t OD = vo->shape[1], OH = vo->shape[2], OW = vo->shape[3];
    int32_t c, od, oh, ow, i, j, q;
    for (c = 0; c < C; ++c) {
        for (od = 0; od < OD; ++od) {
            for (oh = 0; oh < OH; ++oh) {
                for (ow = 0; ow < OW; ++ow) {
                    int64_t sum = 0;
                    for (i = 0; i < l->kernel[0]; ++i) {
                        for (j = 0; j < l->kernel[1]; ++j) {
                            for (q = 0; q < l->kernel[2]; ++q) {
                                const int32_t d = od * l->stride[0] + i, h = oh * l->stride[1] + j;
                                const int32_t w = ow * l->stride[2] + q;
                                sum += x[(((int64_t)c * D + d) * H + h) * W + w];
                            }
                        }
                    }
                    y[(((int64_t)c * OD + od) * OH + oh) * OW + ow] =
                        ef16_sat16(ef16_rshift(sum * l->multiplier, l->shift));
                }
            }
        }
    }
}

static void add(const ef16_layer *l, const int16_t *a, const int16_t *b, int32_t n, int16_t *y)
{
    int32_t e;
    for (e = 0; e < n; ++e) {
        /* a * 2^align is a multiplication, not a << of a possibly negative number */
        const int64_t acc = (int64_t)a[e] * ((int64_t)1 << l->shifts[0]) + (int64_t)b[e] * ((int64_t)1 << l->shifts[1]);
        y[e] = post(acc, l);
    }
}

static void lut(const ef16_layer *l, const int16_t *x, int32_t n, int16_t *y)
{
    int32_t e;
    for (e = 0; e < n; ++e) {
        const int64_t v = x[e];
        /* i = floor(v / 2^s) without >> of a negative number */
        const int64_t i = v >= 0 ? (v >> l->in_shift) : -((-(v + 1)) >> l->in_shift) - 1;
        const int64_t r = v - i * ((int64_t)1 << l->in_shift);
        const int64_t j = i - l->index_min;
        if (j < 0) {
            y[e] = l->table[0];
        } else if (j >= l->table_size - 1) {
            y[e] = l->table[l->table_size - 1];
        } else {
            const int64_t lo = l->table[j], hi = l->table[j + 1];
            y[e] = (int16_t)(lo + ef16_rshift((hi - lo) * r, l->in_shift));
        }
    }
}

int ef16_run(const ef16_model *model, int16_t *arena)
{
    int32_t li, k, n;
    for (li = 0; li < model->n_layers; ++li) {
        const ef16_layer *l = &model->layers[li];
        const ef16_value *vo = &model->values[l->output];
        const ef16_value *vi = &model->values[l->inputs[0]];
        int16_t *y = arena + vo->offset;
        const int16_t *x = arena + vi->offset;
        switch (l->op) {
        case EF16_DENSE:
            dense(l, x, y);
            break;
        case EF16_CONV3D:
            conv3d(l, vi, x, y);
            break;
        case EF16_MAXPOOL3D:
            maxpool3d(l, vi, vo, x, y);
            break;
        case EF16_AVGPOOL3D:
            avgpool3d(l, vi, vo, x, y);
            break;
        case EF16_ADD:
            add(l, x, arena + model->values[l->inputs[1]].offset, vo->size, y);
            break;
        case EF16_LUT:
            lut(l, x, vo->size, y);
            break;
        case EF16_FLATTEN:
            for (k = 0; k < vi->size; ++k) {
                y[k] = x[k];
            }
            break;
        case EF16_CONCAT:
            n = 0;
            for (k = 0; k < l->n_inputs; ++k) {
                const ef16_value *v = &model->values[l->inputs[k]];
                const int16_t *xs = arena + v->offset;
                int32_t e;
                for (e = 0; e < v->size; ++e) {
                    y[n++] = (int16_t)ef16_rshift(xs[e], l->shifts[k]);
                }
            }
            break;
        default:
            return -1;
        }
    }
    return 0;
}

int16_t *ef16_input(const ef16_model *model, int16_t *arena, int32_t i)
{
    return arena + model->values[model->inputs[i]].offset;
}

const int16_t *ef16_output(const ef16_model *model, const int16_t *arena, int32_t i)
{
    return arena + model->values[model->outputs[i]].offset;
}
