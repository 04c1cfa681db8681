"""A 4-bit weight x 8-bit activation linear kernel for the CPU fast path (`fast_path="int4"`).

    w = Int4Weight(linear.weight, linear.bias, group=128)   # packs once
    y = w(x)                                                  # x (m, k) fp32 -> (m, n) fp32

Why a kernel of our own: the paper-size fast step is 8 sequential passes of 1-row matmuls over
the denoiser's weights, bound by the bytes read. 4-bit weights are an eighth of fp32's, but
torch 2.13's CPU int4 op (`_weight_int4pack_mm_for_cpu`) and its int8 weight-only op
(`_weight_int8pack_mm`) on one row of this AVX2 CPU are 4-9x slower than fp32 with fp32
activations and, with bf16 activations, slower than fbgemm's dynamic int8 (measured,
`python benchmarks/inference.py --kernels`), so neither pays.

The math: per output row and group of `group` consecutive inputs, w = scale * q + low with
codes q in [0, 15] (asymmetric min/max rounding) and scale, low in fp16 (stored group-major, so
the kernel's 8 output rows a block read theirs in one load). Each input row is
quantised per group to int8 (absmax / 127, round to nearest even), so a group's dot product is
exact integer arithmetic (AVX2 u8 x s8 multiply-add):
y = sum_groups scale * x_scale * (q . x_q) + low * sum(x) + bias (sum(x) in fp32, exact).
The C source below is compiled once per machine with the system C compiler (`CC`, default
`cc`) into the user cache (`$XDG_CACHE_HOME/irdp`, default ~/.cache/irdp), keyed by its hash,
and called through ctypes (the call releases the GIL, ~4 us of Python per call).
Needs an x86-64 CPU with AVX2, FMA and F16C.

`Int4Block` is one decoder layer's incremental step on these weights in one call
(`irdp_int4_block`: the layer norms, both attentions over caller-owned K/V buffers, an AVX2 GELU
(erf by Abramowitz-Stegun 7.1.26, |error| <= 1.5e-7, or the tanh form) and the residuals), for
the int4 fast path's streaming step (irdp_model/fast_path.py).
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import subprocess
import tempfile
from pathlib import Path

import torch

from irdp_data.errors import ConfigError

__all__ = ["Int4Weight", "GROUPS", "load_library"]

GROUPS = (64, 128, 256)  # a multiple of 64 (one 32-byte load holds 64 codes); <= 256 keeps the int16 sums exact

_SOURCE = r"""
#include <immintrin.h>
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

static inline float hsum8(__m256 v) {
    __m128 s = _mm_add_ps(_mm256_castps256_ps128(v), _mm256_extractf128_ps(v, 1));
    s = _mm_add_ps(s, _mm_movehl_ps(s, s));
    return _mm_cvtss_f32(_mm_add_ss(s, _mm_movehdup_ps(s)));
}

/* 64 codes (32 bytes: byte j = q[j] | q[32 + j] << 4) times 64 int8 inputs, added to 16 int16 sums
   (each sum takes 2 products <= 15 * 127 per 64 inputs: exact up to a group of 256) */
static inline __m256i dot64(const uint8_t *w, const int8_t *x, __m256i acc) {
    const __m256i nib = _mm256_set1_epi8(0x0F);
    __m256i b = _mm256_loadu_si256((const __m256i *)w);
    acc = _mm256_add_epi16(acc, _mm256_maddubs_epi16(_mm256_and_si256(b, nib), _mm256_load_si256((const __m256i *)x)));
    return _mm256_add_epi16(acc, _mm256_maddubs_epi16(_mm256_and_si256(_mm256_srli_epi16(b, 4), nib),
                                                      _mm256_load_si256((const __m256i *)(x + 32))));
}

/* one input row per group to int8 (absmax / 127, round to nearest even): codes xq (k), step xs and sum xsum (k / g) */
static void quantise_row(const float *xi, int64_t k, int64_t g, int8_t *xq, float *xs, float *xsum) {
    const int64_t ng = k / g;
    for (int64_t c = 0; c < ng; c++) {
        const float *xc = xi + c * g;
        __m256 vmax = _mm256_setzero_ps(), vsum = _mm256_setzero_ps();
        const __m256 absm = _mm256_castsi256_ps(_mm256_set1_epi32(0x7fffffff));
        for (int64_t j = 0; j < g; j += 8) {
            __m256 v = _mm256_loadu_ps(xc + j);
            vmax = _mm256_max_ps(vmax, _mm256_and_ps(v, absm));
            vsum = _mm256_add_ps(vsum, v);
        }
        __m128 mx = _mm_max_ps(_mm256_castps256_ps128(vmax), _mm256_extractf128_ps(vmax, 1));
        mx = _mm_max_ps(mx, _mm_movehl_ps(mx, mx));
        mx = _mm_max_ss(mx, _mm_movehdup_ps(mx));
        float amax = _mm_cvtss_f32(mx), sum = hsum8(vsum);
        float s = amax / 127.f, inv = s > 0.f ? 1.f / s : 0.f;
        const __m256 vinv = _mm256_set1_ps(inv);
        for (int64_t j = 0; j < g; j += 32) {
            __m256i a = _mm256_cvtps_epi32(_mm256_mul_ps(_mm256_loadu_ps(xc + j), vinv));
            __m256i b = _mm256_cvtps_epi32(_mm256_mul_ps(_mm256_loadu_ps(xc + j + 8), vinv));
            __m256i c2 = _mm256_cvtps_epi32(_mm256_mul_ps(_mm256_loadu_ps(xc + j + 16), vinv));
            __m256i d2 = _mm256_cvtps_epi32(_mm256_mul_ps(_mm256_loadu_ps(xc + j + 24), vinv));
            __m256i ab = _mm256_packs_epi32(a, b), cd = _mm256_packs_epi32(c2, d2);
            __m256i p = _mm256_packs_epi16(ab, cd); /* the packs interleave 128-bit lanes */
            p = _mm256_permutevar8x32_epi32(p, _mm256_setr_epi32(0, 4, 1, 5, 2, 6, 3, 7));
            _mm256_store_si256((__m256i *)(xq + c * g + j), p);
        }
        xs[c] = s;
        xsum[c] = sum;
    }
}

/* output rows r .. r + 7 of input row i (8 rows share each input load; scale and low group-major, (k / g, n)) */
static inline void rows8(const int8_t *xq, const float *xs, const float *xsum, int64_t k, const uint8_t *w,
                         const uint16_t *scale, const uint16_t *low, const float *bias, float *y, int64_t r, int64_t g,
                         int64_t n) {
    const int64_t ng = k / g, sub = g / 64, rb = k / 2;
    const __m256i ones = _mm256_set1_epi16(1);
    __m256 acc = _mm256_setzero_ps();
    const uint8_t *wr = w + r * rb;
    for (int64_t c = 0; c < ng; c++) {
        __m256i d0 = _mm256_setzero_si256(), d1 = d0, d2 = d0, d3 = d0, d4 = d0, d5 = d0, d6 = d0, d7 = d0;
        for (int64_t u = 0; u < sub; u++) {
            const int64_t off = (c * sub + u) * 32;
            const int8_t *xb = xq + (c * sub + u) * 64;
            /* the hardware prefetcher alone runs ~1.5x slower on the cold weights (measured); one line (2 blocks)
               a row, 8 KB ahead (4 KB: ~7% slower over the paper layers with 8 rows a block) */
            if (!(u & 1))
                for (int t = 0; t < 8; t++) _mm_prefetch((const char *)(wr + t * rb + off + 8192), _MM_HINT_T0);
            d0 = dot64(wr + off, xb, d0);
            d1 = dot64(wr + rb + off, xb, d1);
            d2 = dot64(wr + 2 * rb + off, xb, d2);
            d3 = dot64(wr + 3 * rb + off, xb, d3);
            d4 = dot64(wr + 4 * rb + off, xb, d4);
            d5 = dot64(wr + 5 * rb + off, xb, d5);
            d6 = dot64(wr + 6 * rb + off, xb, d6);
            d7 = dot64(wr + 7 * rb + off, xb, d7);
        }
        /* the 8 rows' integer sums into one vector, row t in lane t, then one fp32 multiply-add for all 8 rows
           (a scalar scale per row and group cost ~40% of the instructions) */
        __m256i h01 = _mm256_hadd_epi32(_mm256_madd_epi16(d0, ones), _mm256_madd_epi16(d1, ones));
        __m256i h23 = _mm256_hadd_epi32(_mm256_madd_epi16(d2, ones), _mm256_madd_epi16(d3, ones));
        __m256i h45 = _mm256_hadd_epi32(_mm256_madd_epi16(d4, ones), _mm256_madd_epi16(d5, ones));
        __m256i h67 = _mm256_hadd_epi32(_mm256_madd_epi16(d6, ones), _mm256_madd_epi16(d7, ones));
        __m256i h0123 = _mm256_hadd_epi32(h01, h23), h4567 = _mm256_hadd_epi32(h45, h67);
        __m256i sums = _mm256_add_epi32(_mm256_permute2x128_si256(h0123, h4567, 0x20),
                                        _mm256_permute2x128_si256(h0123, h4567, 0x31));
        __m256 sc = _mm256_cvtph_ps(_mm_loadu_si128((const __m128i *)(scale + c * n + r)));
        __m256 lo = _mm256_cvtph_ps(_mm_loadu_si128((const __m128i *)(low + c * n + r)));
        acc = _mm256_fmadd_ps(_mm256_cvtepi32_ps(sums), _mm256_mul_ps(sc, _mm256_set1_ps(xs[c])), acc);
        acc = _mm256_fmadd_ps(lo, _mm256_set1_ps(xsum[c]), acc);
    }
    if (bias) acc = _mm256_add_ps(acc, _mm256_loadu_ps(bias + r));
    _mm256_storeu_ps(y + r, acc);
}

/* output row r of input row i (the last n % 8 rows) */
static inline void row1(const int8_t *xq, const float *xs, const float *xsum, int64_t k, const uint8_t *w,
                        const uint16_t *scale, const uint16_t *low, const float *bias, float *y, int64_t r, int64_t g,
                        int64_t n) {
    const int64_t ng = k / g, sub = g / 64, rb = k / 2;
    const __m256i ones = _mm256_set1_epi16(1);
    __m256 a = _mm256_setzero_ps();
    float z = 0.f;
    for (int64_t c = 0; c < ng; c++) {
        __m256i d = _mm256_setzero_si256();
        for (int64_t u = 0; u < sub; u++) d = dot64(w + r * rb + (c * sub + u) * 32, xq + (c * sub + u) * 64, d);
        a = _mm256_fmadd_ps(_mm256_cvtepi32_ps(_mm256_madd_epi16(d, ones)), _mm256_set1_ps(_cvtsh_ss(scale[c * n + r]) * xs[c]), a);
        z += _cvtsh_ss(low[c * n + r]) * xsum[c];
    }
    y[r] = hsum8(a) + z + (bias ? bias[r] : 0.f);
}

/* y (m, n) = x (m, k) W^T + bias; W as codes (n, k / 2), scale and low (k / g, n) fp16 (group-major: 8 rows' scales
   in one load); bias may be NULL. One thread: splitting the output rows over 2 OpenMP threads (torch's pool) was
   slower on the shared 2-core machine (docs/evaluation.md). */
void irdp_int4_linear(const float *x, int64_t m, int64_t k, const uint8_t *w, const uint16_t *scale, const uint16_t *low,
                      const float *bias, float *y, int64_t n, int64_t g) {
    const int64_t ng = k / g, blocks = n / 8;
    int8_t *xq = aligned_alloc(32, (size_t)(m * k + 32));
    float *xs = malloc(sizeof(float) * 2 * (size_t)(m * ng + 1)), *xsum = xs + m * ng;
    for (int64_t i = 0; i < m; i++) quantise_row(x + i * k, k, g, xq + i * k, xs + i * ng, xsum + i * ng);
    for (int64_t b = 0; b < blocks; b++)
        for (int64_t i = 0; i < m; i++) rows8(xq + i * k, xs + i * ng, xsum + i * ng, k, w, scale, low, bias, y + i * n, 8 * b, g, n);
    for (int64_t i = 0; i < m; i++)
        for (int64_t r = 8 * blocks; r < n; r++) row1(xq + i * k, xs + i * ng, xsum + i * ng, k, w, scale, low, bias, y + i * n, r, g, n);
    free(xq);
    free(xs);
}

/* ---- one decoder layer's incremental step for batch 1 (irdp_model/fast_path.py: Int4Block) ---- */

typedef struct {
    const uint8_t *codes;
    const uint16_t *scale, *low;
    const float *bias;
    int64_t n, k;
} irdp_lin;

typedef struct {
    irdp_lin lin[7]; /* self q, self kv, self out, cross q, cross out, fc1, fc2 */
    const float *ln_w[3], *ln_b[3];
    double eps[3];
    int64_t d, heads, dk, group, gelu_tanh;
} irdp_block;

static void lin_apply(const irdp_lin *l, const float *x, int64_t m, float *y, int64_t g) {
    irdp_int4_linear(x, m, l->k, l->codes, l->scale, l->low, l->bias, y, l->n, g);
}

static inline float dot_f32(const float *a, const float *b, int64_t n) {
    __m256 acc = _mm256_setzero_ps();
    int64_t j = 0;
    for (; j + 8 <= n; j += 8) acc = _mm256_fmadd_ps(_mm256_loadu_ps(a + j), _mm256_loadu_ps(b + j), acc);
    float s = hsum8(acc);
    for (; j < n; j++) s += a[j] * b[j];
    return s;
}

/* y = (x - mean) / sqrt(var + eps) * w + b per row (biased variance, as torch.layer_norm) */
static void layer_norm_rows(const float *x, int64_t m, int64_t d, const float *w, const float *b, float eps, float *y) {
    for (int64_t i = 0; i < m; i++) {
        const float *xi = x + i * d;
        float *yi = y + i * d;
        __m256 acc = _mm256_setzero_ps();
        int64_t j = 0;
        for (; j + 8 <= d; j += 8) acc = _mm256_add_ps(acc, _mm256_loadu_ps(xi + j));
        float sum = hsum8(acc);
        for (; j < d; j++) sum += xi[j];
        const float mean = sum / (float)d;
        const __m256 vm = _mm256_set1_ps(mean);
        acc = _mm256_setzero_ps();
        for (j = 0; j + 8 <= d; j += 8) {
            __m256 c = _mm256_sub_ps(_mm256_loadu_ps(xi + j), vm);
            acc = _mm256_fmadd_ps(c, c, acc);
        }
        float var = hsum8(acc);
        for (; j < d; j++) var += (xi[j] - mean) * (xi[j] - mean);
        const float rstd = 1.f / sqrtf(var / (float)d + eps);
        for (j = 0; j < d; j++) yi[j] = (xi[j] - mean) * rstd * w[j] + b[j];
    }
}

/* e^x for x in [-87, 88] (Cephes' single-precision polynomial, ~1 ulp) */
static inline __m256 exp256(__m256 x) {
    x = _mm256_min_ps(_mm256_max_ps(x, _mm256_set1_ps(-87.f)), _mm256_set1_ps(88.f));
    __m256 fx = _mm256_round_ps(_mm256_mul_ps(x, _mm256_set1_ps(1.44269504088896341f)),
                                _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC);
    x = _mm256_fnmadd_ps(fx, _mm256_set1_ps(0.693359375f), x);
    x = _mm256_fnmadd_ps(fx, _mm256_set1_ps(-2.12194440e-4f), x);
    __m256 y = _mm256_set1_ps(1.9875691500e-4f);
    y = _mm256_fmadd_ps(y, x, _mm256_set1_ps(1.3981999507e-3f));
    y = _mm256_fmadd_ps(y, x, _mm256_set1_ps(8.3334519073e-3f));
    y = _mm256_fmadd_ps(y, x, _mm256_set1_ps(4.1665795894e-2f));
    y = _mm256_fmadd_ps(y, x, _mm256_set1_ps(1.6666665459e-1f));
    y = _mm256_fmadd_ps(y, x, _mm256_set1_ps(5.0000001201e-1f));
    y = _mm256_fmadd_ps(y, _mm256_mul_ps(x, x), _mm256_add_ps(x, _mm256_set1_ps(1.f)));
    __m256i e = _mm256_slli_epi32(_mm256_add_epi32(_mm256_cvtps_epi32(fx), _mm256_set1_epi32(127)), 23);
    return _mm256_mul_ps(y, _mm256_castsi256_ps(e));
}

/* GELU in place: exact (erf, Abramowitz-Stegun 7.1.26, |error| <= 1.5e-7) or the tanh form */
static void gelu_inplace(float *u, int64_t n, int64_t tanh_form) {
    const __m256 half = _mm256_set1_ps(0.5f), one = _mm256_set1_ps(1.f);
    const __m256 absm = _mm256_castsi256_ps(_mm256_set1_epi32(0x7fffffff));
    int64_t j = 0;
    for (; j + 8 <= n; j += 8) {
        __m256 x = _mm256_loadu_ps(u + j), t;
        if (tanh_form) { /* tanh(z) = 1 - 2 / (e^2z + 1) */
            __m256 z = _mm256_mul_ps(_mm256_set1_ps(0.7978845608028654f),
                                     _mm256_fmadd_ps(_mm256_mul_ps(_mm256_set1_ps(0.044715f), x), _mm256_mul_ps(x, x), x));
            __m256 e = exp256(_mm256_mul_ps(_mm256_set1_ps(2.f), z));
            t = _mm256_sub_ps(one, _mm256_div_ps(_mm256_set1_ps(2.f), _mm256_add_ps(e, one)));
        } else { /* erf(x / sqrt 2), odd */
            __m256 z = _mm256_mul_ps(x, _mm256_set1_ps(0.70710678118654752f));
            __m256 a = _mm256_min_ps(_mm256_and_ps(z, absm), _mm256_set1_ps(4.f)); /* erf(4) = 1 in fp32 */
            __m256 r = _mm256_div_ps(one, _mm256_fmadd_ps(_mm256_set1_ps(0.3275911f), a, one));
            __m256 p = _mm256_set1_ps(1.061405429f);
            p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(-1.453152027f));
            p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(1.421413741f));
            p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(-0.284496736f));
            p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(0.254829592f));
            p = _mm256_mul_ps(p, r);
            __m256 erf_a = _mm256_fnmadd_ps(p, exp256(_mm256_sub_ps(_mm256_setzero_ps(), _mm256_mul_ps(a, a))), one);
            t = _mm256_or_ps(erf_a, _mm256_andnot_ps(absm, z)); /* the sign of z */
        }
        _mm256_storeu_ps(u + j, _mm256_mul_ps(_mm256_mul_ps(half, x), _mm256_add_ps(one, t)));
    }
    for (; j < n; j++) {
        float x = u[j];
        u[j] = tanh_form ? 0.5f * x * (1.f + tanhf(0.7978845608028654f * (x + 0.044715f * x * x * x)))
                         : 0.5f * x * (1.f + erff(x * 0.70710678118654752f));
    }
}

/* softmax(q k^T / sqrt(dk)) v per query row and head; row i sees keys [0, last - (m - 1 - i)) when causal, else [0, last) */
static void attend(const float *q, int64_t m, int64_t heads, int64_t dk, const float *k, const float *v, int64_t hs,
                   int64_t last, int64_t causal, float *y, float *s) {
    const int64_t d = heads * dk;
    const float scale = 1.f / sqrtf((float)dk);
    for (int64_t i = 0; i < m; i++) {
        const int64_t nk = causal ? last - (m - 1 - i) : last;
        for (int64_t h = 0; h < heads; h++) {
            const float *qi = q + i * d + h * dk, *kh = k + h * hs, *vh = v + h * hs;
            float mx = -INFINITY, sum = 0.f;
            for (int64_t j = 0; j < nk; j++) {
                s[j] = dot_f32(qi, kh + j * dk, dk) * scale;
                mx = s[j] > mx ? s[j] : mx;
            }
            for (int64_t j = 0; j < nk; j++) sum += (s[j] = expf(s[j] - mx));
            float *yi = y + i * d + h * dk;
            for (int64_t c = 0; c < dk; c++) yi[c] = 0.f;
            for (int64_t j = 0; j < nk; j++) {
                const float p = s[j] / sum, *vj = vh + j * dk;
                for (int64_t c = 0; c < dk; c++) yi[c] += p * vj[c];
            }
        }
    }
}

static inline void add_rows(float *x, const float *t, int64_t n) {
    for (int64_t j = 0; j < n; j++) x[j] += t[j];
}

/* DecoderBlock.forward on rows pos .. pos + m - 1 of one sequence (pre-LN; eval: no dropout), x_in (m, d) -> x (m, d).
   Writes the rows' self-attention keys/values into the cache (self_k / self_v: (heads, capacity, dk), head stride
   self_hs) at pos.. and attends to its rows [0, pos + i]; cross-attends to the memory (mem_k / mem_v, head stride
   mem_hs), rows [0, mem_len - (m - 1 - i)) when mem_causal (fast tokens), else [0, mem_len). */
void irdp_int4_block(const irdp_block *B, const float *x_in, float *x, int64_t m, int64_t pos, float *self_k,
                     float *self_v, int64_t self_hs, const float *mem_k, const float *mem_v, int64_t mem_hs,
                     int64_t mem_len, int64_t mem_causal) {
    const int64_t d = B->d, dk = B->dk, heads = B->heads, hid = B->lin[5].n, g = B->group;
    const int64_t ns = (pos + m > mem_len ? pos + m : mem_len) + 8;
    float *buf = malloc(sizeof(float) * (size_t)(m * (6 * d + hid) + ns));
    float *h = buf, *q = h + m * d, *kv = q + m * d, *y = kv + 2 * m * d, *t = y + m * d, *u = t + m * d, *s = u + m * hid;
    if (x != x_in) memcpy(x, x_in, sizeof(float) * (size_t)(m * d));
    /* self-attention */
    layer_norm_rows(x, m, d, B->ln_w[0], B->ln_b[0], (float)B->eps[0], h);
    lin_apply(&B->lin[0], h, m, q, g);
    lin_apply(&B->lin[1], h, m, kv, g);
    for (int64_t i = 0; i < m; i++)
        for (int64_t hh = 0; hh < heads; hh++) {
            memcpy(self_k + hh * self_hs + (pos + i) * dk, kv + i * 2 * d + hh * dk, sizeof(float) * (size_t)dk);
            memcpy(self_v + hh * self_hs + (pos + i) * dk, kv + i * 2 * d + d + hh * dk, sizeof(float) * (size_t)dk);
        }
    attend(q, m, heads, dk, self_k, self_v, self_hs, pos + m, 1, y, s);
    lin_apply(&B->lin[2], y, m, t, g);
    add_rows(x, t, m * d);
    /* cross-attention to [time, slow..., fast...] */
    layer_norm_rows(x, m, d, B->ln_w[1], B->ln_b[1], (float)B->eps[1], h);
    lin_apply(&B->lin[3], h, m, q, g);
    attend(q, m, heads, dk, mem_k, mem_v, mem_hs, mem_len, mem_causal, y, s);
    lin_apply(&B->lin[4], y, m, t, g);
    add_rows(x, t, m * d);
    /* MLP */
    layer_norm_rows(x, m, d, B->ln_w[2], B->ln_b[2], (float)B->eps[2], h);
    lin_apply(&B->lin[5], h, m, u, g);
    gelu_inplace(u, m * hid, B->gelu_tanh);
    lin_apply(&B->lin[6], u, m, t, g);
    add_rows(x, t, m * d);
    free(buf);
}
"""

_FLAGS = ["-O3", "-mavx2", "-mfma", "-mf16c", "-shared", "-fPIC"]
_LIBS = ["-lm"]  # after the source: erff, expf, tanhf
_lib: ctypes.CDLL | None = None


def _cache_dir() -> Path:
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "irdp"


def load_library() -> ctypes.CDLL:
    """The compiled kernel (compiled on first use, then from the cache); ConfigError if it cannot be."""
    global _lib
    if _lib is not None:
        return _lib
    if torch.backends.cpu.get_cpu_capability() not in ("AVX2", "AVX512"):
        raise ConfigError(
            f"inference.fast_path int4: needs an x86-64 CPU with AVX2, this one has {torch.backends.cpu.get_cpu_capability()}"
        )
    cc = os.environ.get("CC", "cc")
    tag = hashlib.sha256((_SOURCE + cc + " ".join(_FLAGS + _LIBS)).encode()).hexdigest()[:16]
    lib_path = _cache_dir() / f"int4_linear_{tag}.so"
    if not lib_path.exists():
        lib_path.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=lib_path.parent) as tmp:
            src, out = Path(tmp) / "int4_linear.c", Path(tmp) / lib_path.name
            src.write_text(_SOURCE)
            try:
                res = subprocess.run([cc, *_FLAGS, str(src), "-o", str(out), *_LIBS], capture_output=True, text=True)
            except FileNotFoundError:
                raise ConfigError(
                    f"inference.fast_path int4: compiles its kernel with a C compiler; {cc!r} not found (set CC)"
                ) from None
            if res.returncode != 0:
                last = (res.stderr.strip().splitlines() or ["no message"])[-1]
                raise ConfigError(f"inference.fast_path int4: compiling the kernel with {cc} failed: {last}")
            os.replace(out, lib_path)  # atomic: a concurrent process sees the old name or the whole file
    lib = ctypes.CDLL(str(lib_path))
    fn = lib.irdp_int4_linear
    fn.restype = None
    p, i64 = ctypes.c_void_p, ctypes.c_int64
    fn.argtypes = [p, i64, i64, p, p, p, p, p, i64, i64]
    blk = lib.irdp_int4_block
    blk.restype = None
    blk.argtypes = [p, p, p, i64, i64, p, p, i64, p, p, i64, i64, i64]
    _lib = lib
    return lib


def _fp16_toward(v: torch.Tensor, direction: float) -> torch.Tensor:
    """v in fp16, rounded toward `direction` (-inf or inf) where the nearest fp16 lies the other way."""
    h = v.half()
    off = h.float() < v if direction > 0 else h.float() > v
    return torch.where(off, torch.nextafter(h, torch.full_like(h, direction)), h)


class Int4Weight:
    """A linear layer's weight (and bias) as 4-bit codes with per-group scale and offset; callable on (m, k) fp32."""

    def __init__(self, weight: torch.Tensor, bias: torch.Tensor | None, group: int = 128) -> None:
        n, k = weight.shape
        if group not in GROUPS or k % group:
            raise ConfigError(f"inference.fast_path int4: in_features {k} is not a multiple of the group {group}")
        self._fn = load_library().irdp_int4_linear
        w = weight.detach().float().reshape(n, k // group, group)
        low, high = w.amin(-1), w.amax(-1)
        # scale and offset in fp16 (~6% fewer bytes a step, ~10% faster kernels, measured); the codes are rounded
        # against the fp16 values, so the weight is exactly scale * q + low as the kernel reads them
        low = _fp16_toward(low, -torch.inf)  # rounded down and the scale up: 16 levels still span the group
        scale = _fp16_toward(((high - low.float()) / 15.0).clamp_min(2**-24), torch.inf)  # >= fp16's least step
        q = torch.round((w - low.float()[..., None]) / scale.float()[..., None]).clamp(0, 15).to(torch.uint8)
        q = q.reshape(n, k // 64, 2, 32)  # byte j of a 64-block: code j low, code 32 + j high
        self.codes = (q[:, :, 0] | (q[:, :, 1] << 4)).reshape(n, k // 2).contiguous()
        # the kernel reads them group-major (k / group, n); (n, k / group) views for dequantized() and tests
        self.scale, self.low = scale.T.contiguous().T, low.T.contiguous().T
        self.bias = None if bias is None else bias.detach().float().contiguous()
        self.out_features, self.in_features, self.group = n, k, group
        self._ptrs = (
            self.codes.data_ptr(),
            self.scale.data_ptr(),
            self.low.data_ptr(),
            None if self.bias is None else self.bias.data_ptr(),
        )

    def dequantized(self) -> torch.Tensor:
        """The fp32 weight the codes stand for, (n, k) (for tests and error estimates)."""
        n, k, g = self.out_features, self.in_features, self.group
        q = self.codes.reshape(n, k // 64, 1, 32)
        q = torch.cat([q & 0x0F, q >> 4], dim=2).reshape(n, k // g, g).float()
        return (q * self.scale.float()[..., None] + self.low.float()[..., None]).reshape(n, k)

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        if x.dtype is not torch.float32 or not x.is_contiguous():
            x = x.float().contiguous()
        m = x.shape[0]
        if x.dim() != 2 or x.shape[1] != self.in_features:
            raise ValueError(f"Int4Weight: expected input (m, {self.in_features}), got {tuple(x.shape)}")
        y = torch.empty(m, self.out_features)
        codes, scale, low, bias = self._ptrs
        self._fn(
            x.data_ptr(), m, self.in_features, codes, scale, low, bias, y.data_ptr(), self.out_features, self.group
        )
        return y


class _Lin(ctypes.Structure):
    _fields_ = [
        ("codes", ctypes.c_void_p),
        ("scale", ctypes.c_void_p),
        ("low", ctypes.c_void_p),
        ("bias", ctypes.c_void_p),
        ("n", ctypes.c_int64),
        ("k", ctypes.c_int64),
    ]


class _Block(ctypes.Structure):  # irdp_block in the C source, field for field
    _fields_ = [
        ("lin", _Lin * 7),
        ("ln_w", ctypes.c_void_p * 3),
        ("ln_b", ctypes.c_void_p * 3),
        ("eps", ctypes.c_double * 3),
        ("d", ctypes.c_int64),
        ("heads", ctypes.c_int64),
        ("dk", ctypes.c_int64),
        ("group", ctypes.c_int64),
        ("gelu_tanh", ctypes.c_int64),
    ]


class Int4Block:
    """One pre-LN decoder layer's incremental step for one sequence in a single C call (`irdp_int4_block`):
    layer norm, self-attention over a key/value cache, cross-attention over a memory, GELU MLP, the
    residuals, with the layer's 7 linear layers as `Int4Weight`s (order: self q, self kv, self out,
    cross q, cross out, fc1, fc2) and norms (weight, bias, eps) x 3. The same math as the torch ops on
    those weights (irdp_model/model.py DecoderBlock) to float rounding: what replaces ~25 torch op
    calls a layer (their per-call overhead, not the arithmetic, is most of a 1-row layer's time)."""

    def __init__(
        self,
        linears: list[Int4Weight],
        norms: list[tuple[torch.Tensor, torch.Tensor, float]],
        heads: int,
        gelu_tanh: bool = False,
    ) -> None:
        if len(linears) != 7 or len(norms) != 3:
            raise ValueError(f"Int4Block: expected 7 linear layers and 3 norms, got {len(linears)} and {len(norms)}")
        d = linears[0].in_features
        hid = linears[5].out_features
        shapes = [(d, d), (2 * d, d), (d, d), (d, d), (d, d), (hid, d), (d, hid)]
        got = [(w.out_features, w.in_features) for w in linears]
        if got != shapes or d % heads or len({w.group for w in linears}) != 1:
            raise ValueError(
                f"Int4Block: expected (out, in) {shapes} in one group and {heads} heads dividing {d}, got {got}"
            )
        self._fn = load_library().irdp_int4_block
        self.linears = linears
        self.norms = [
            (w.detach().float().contiguous(), b.detach().float().contiguous(), float(eps)) for w, b, eps in norms
        ]
        if any(w.shape != (d,) or b.shape != (d,) for w, b, _ in self.norms):
            raise ValueError(f"Int4Block: expected norms of width {d}")
        self.d, self.heads, self.dk = d, heads, d // heads
        s = _Block()
        for i, w in enumerate(linears):
            codes, scale, low, bias = w._ptrs
            s.lin[i] = _Lin(codes, scale, low, bias, w.out_features, w.in_features)
        for i, (w, b, eps) in enumerate(self.norms):
            s.ln_w[i], s.ln_b[i], s.eps[i] = w.data_ptr(), b.data_ptr(), eps
        s.d, s.heads, s.dk, s.group, s.gelu_tanh = d, heads, self.dk, linears[0].group, int(gelu_tanh)
        self._struct = s
        self._ref = ctypes.addressof(s)

    def __call__(
        self,
        x: torch.Tensor,
        pos: int,
        self_kv: torch.Tensor,
        mem_k: torch.Tensor,
        mem_v: torch.Tensor,
        mem_causal: bool,
    ) -> torch.Tensor:
        """x (m, d) fp32: rows pos .. pos + m - 1. self_kv (2, 1, heads, capacity, dk) contiguous: the cache,
        rows [0, pos) read, rows pos .. written. mem_k / mem_v (1, heads, L, dk), rows contiguous: the memory;
        with mem_causal row i sees its first L - (m - 1 - i) rows, else all L. Returns the layer's output (m, d)."""
        m, d, dk = x.shape[0], self.d, self.dk
        if x.dim() != 2 or x.shape[1] != d or x.dtype is not torch.float32 or not x.is_contiguous():
            raise ValueError(f"Int4Block: expected contiguous fp32 rows (m, {d}), got {tuple(x.shape)} {x.dtype}")
        if (
            self_kv.shape[:3] != (2, 1, self.heads)
            or self_kv.shape[4] != dk
            or pos + m > self_kv.shape[3]
            or not self_kv.is_contiguous()
        ):
            raise ValueError(f"Int4Block: cache {tuple(self_kv.shape)} cannot take rows {pos} .. {pos + m - 1}")
        if (
            mem_k.shape[:2] != (1, self.heads)
            or mem_k.stride(-1) != 1
            or mem_k.stride(-2) != dk
            or mem_v.shape != mem_k.shape
            or mem_v.stride() != mem_k.stride()
        ):
            raise ValueError(f"Int4Block: expected memory rows (1, {self.heads}, L, {dk}) contiguous in a row")
        out = torch.empty_like(x)
        base = self_kv.data_ptr()
        self._fn(
            self._ref,
            x.data_ptr(),
            out.data_ptr(),
            m,
            pos,
            base,
            base + 4 * self_kv.stride(0),
            self_kv.stride(2),
            mem_k.data_ptr(),
            mem_v.data_ptr(),
            mem_k.stride(1),
            mem_k.shape[2],
            int(mem_causal),
        )
        return out
