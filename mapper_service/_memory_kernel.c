/* The memory's per-cell loops (mapper_service/memory.py), compiled: the same rule as its
 * NumPy path, cell for cell and bit for bit (tests/unit/test_memory_kernel.py runs the two
 * side by side). NumPy spends a pass over the whole grid per operation (about a dozen per
 * scan); here each cell is visited once to recall and once to learn, and a tile of the grid
 * whose raster cells nobody wrote within the memory's window is not read at all.
 *
 * Optional: where it cannot be built (no C compiler), memory.py runs its NumPy path.
 * Built with -ffp-contract=off so that no multiply-add is fused: the points' coordinates must
 * round exactly as NumPy's separate multiplies and adds do.
 *
 * The raster (int32 per cell: when it was last seen free, or a value older than any window)
 * has 2**bits cells a side; `blocks` holds, per BLOCK x BLOCK cells of it, the newest time
 * written there (an upper bound: clearing cells leaves it; only Memory.clear resets it). A
 * grid cell (row r, column c) reads raster cell (u, v) with
 *   u = ((xc[c] + xr[r]) >> 16) & m,  v = ((yc[c] + yr[r]) >> 16) & m,  m = 2**bits - 1,
 * the fixed-point coordinates memory.py computes (its `_axes`), all positive. */

#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdint.h>
#include <string.h>

#define FIX 16
#define BLOCK_BITS 4 /* the raster's blocks: 16 x 16 cells */
#define TILE 16      /* the grid's tiles, judged by the blocks their cells can read */
#define MAX_SIDE 8192 /* the largest grid side: the memory's raster is at most 8192 a side */

typedef struct {
    Py_buffer b[11];
    int n;
} Buffers;

static void release(Buffers *bs) {
    for (int i = 0; i < bs->n; i++) PyBuffer_Release(&bs->b[i]);
    bs->n = 0;
}

/* Take obj's buffer (contiguous, writable if asked) of exactly `count` items of `item` bytes. */
static void *take(Buffers *bs, PyObject *obj, Py_ssize_t count, Py_ssize_t item, int writable,
                  const char *what) {
    Py_buffer *b = &bs->b[bs->n];
    if (PyObject_GetBuffer(obj, b, writable ? PyBUF_WRITABLE | PyBUF_C_CONTIGUOUS
                                            : PyBUF_C_CONTIGUOUS) < 0)
        return NULL;
    bs->n++;
    if (b->itemsize != item || b->len != count * item) {
        PyErr_Format(PyExc_ValueError, "%s: %zd items of %zd bytes expected, not %zd bytes",
                     what, count, item, b->len);
        return NULL;
    }
    return b->buf;
}

static int check_grid(Py_ssize_t w, Py_ssize_t h) {
    if (w < 1 || h < 1 || w > MAX_SIDE || h > MAX_SIDE) {
        PyErr_Format(PyExc_ValueError, "a grid of 1 to 8192 cells a side, not %zd x %zd", w, h);
        return 0;
    }
    return 1;
}

static int check_bits(int bits) {
    if (bits < BLOCK_BITS || bits > 13) {
        PyErr_Format(PyExc_ValueError, "raster bits must be %d to 13, not %d", BLOCK_BITS, bits);
        return 0;
    }
    return 1;
}

/* Bit 8k + 7 set for each byte k of x that is zero, and no other (no borrow between bytes). */
static inline uint64_t zero_bytes(uint64_t x) {
    const uint64_t low7 = 0x7F7F7F7F7F7F7F7FULL;
    return ~(((x & low7) + low7) | x | low7);
}

/* The eight bytes at p, as one word; and the lowest-addressed byte a zero_bytes word flags. */
static inline uint64_t load8(const int8_t *p) {
    uint64_t x;
    memcpy(&x, p, 8);
    return x;
}

static inline int first_byte(uint64_t z) {
#if defined(__BYTE_ORDER__) && __BYTE_ORDER__ == __ORDER_BIG_ENDIAN__
    return __builtin_clzll(z) >> 3;
#else
    return __builtin_ctzll(z) >> 3;
#endif
}

static inline uint64_t drop_byte(uint64_t z, int k) {
#if defined(__BYTE_ORDER__) && __BYTE_ORDER__ == __ORDER_BIG_ENDIAN__
    return z & ~(0x80ULL << (56 - 8 * k));
#else
    (void)k;
    return z & (z - 1);
#endif
}

#define ONES 0x0101010101010101ULL

/* Whether any raster block the cells of the tile (rows r0..r1, columns c0..c1) read holds a
 * time at or after `oldest`. xc and xr (yc, yr) are monotonic, so the tile's coordinates lie
 * between the sums of their ends. */
static int tile_fresh(const int32_t *blocks, int bits, const int32_t *xc, const int32_t *yc,
                      const int32_t *xr, const int32_t *yr, Py_ssize_t r0, Py_ssize_t r1,
                      Py_ssize_t c0, Py_ssize_t c1, int32_t oldest) {
    const int32_t bm = (1 << (bits - BLOCK_BITS)) - 1;
    int32_t ulo = (xc[c0] < xc[c1] ? xc[c0] : xc[c1]) + (xr[r0] < xr[r1] ? xr[r0] : xr[r1]);
    int32_t uhi = (xc[c0] > xc[c1] ? xc[c0] : xc[c1]) + (xr[r0] > xr[r1] ? xr[r0] : xr[r1]);
    int32_t vlo = (yc[c0] < yc[c1] ? yc[c0] : yc[c1]) + (yr[r0] < yr[r1] ? yr[r0] : yr[r1]);
    int32_t vhi = (yc[c0] > yc[c1] ? yc[c0] : yc[c1]) + (yr[r0] > yr[r1] ? yr[r0] : yr[r1]);
    const int shift = FIX + BLOCK_BITS;
    for (int32_t bv = vlo >> shift; bv <= vhi >> shift; bv++)
        for (int32_t bu = ulo >> shift; bu <= uhi >> shift; bu++)
            if (blocks[((bv & bm) << (bits - BLOCK_BITS)) | (bu & bm)] >= oldest) return 1;
    return 0;
}

/* now, in the block of raster cell (u, v), unless it is the block the row's last free cell
 * wrote (*last: its index). */
static inline void mark_block(int32_t *blocks, int bits, int32_t u, int32_t v, int32_t now,
                              Py_ssize_t *last) {
    const Py_ssize_t k = ((Py_ssize_t)(v >> BLOCK_BITS) << (bits - BLOCK_BITS)) | (u >> BLOCK_BITS);
    if (k != *last) {
        blocks[k] = blocks[k] > now ? blocks[k] : now;
        *last = k;
    }
}

/* One free cell of the grid: now, in its raster cell and (mark_block) that cell's block. */
static inline void learn_cell(int32_t *cells, int32_t *blocks, int bits, const int32_t *xc,
                              const int32_t *yc, int32_t ur, int32_t vr, Py_ssize_t c,
                              int32_t now, Py_ssize_t *last) {
    const int32_t m = (1 << bits) - 1;
    const int32_t u = ((xc[c] + ur) >> FIX) & m, v = ((yc[c] + vr) >> FIX) & m;
    cells[((Py_ssize_t)v << bits) | u] = now;
    mark_block(blocks, bits, u, v, now, last);
}

/* Row r of the grid learnt: its free cells written (now) in the raster cells they read. */
typedef void (*LearnFn)(int32_t *, int32_t *, int, const int8_t *, Py_ssize_t, const int32_t *,
                        const int32_t *, const int32_t *, const int32_t *, Py_ssize_t, int32_t,
                        int8_t);

static void learn_row(int32_t *cells, int32_t *blocks, int bits, const int8_t *data,
                      Py_ssize_t w, const int32_t *xc, const int32_t *yc, const int32_t *xr,
                      const int32_t *yr, Py_ssize_t r, int32_t now, int8_t fv) {
    const int8_t *d = data + r * w;
    const int32_t ur = xr[r], vr = yr[r];
    const uint64_t free8 = ONES * (uint8_t)fv;
    Py_ssize_t c = 0, last = -1;
    for (; c + 8 <= w; c += 8) { /* eight cells at a time: the free ones */
        for (uint64_t z = zero_bytes(load8(d + c) ^ free8); z;) {
            const int k = first_byte(z);
            z = drop_byte(z, k);
            learn_cell(cells, blocks, bits, xc, yc, ur, vr, c + k, now, &last);
        }
    }
    for (; c < w; c++)
        if (d[c] == fv) learn_cell(cells, blocks, bits, xc, yc, ur, vr, c, now, &last);
}

/* Columns c0..c1 - 1 of a row (offsets ur, vr; d, o, a: that row's data, out and age, out
 * and age already as the scan left them): each unknown cell whose raster cell was seen free
 * since oldest, free and aged. Returns how many. Every cell is read, without a branch: most
 * are unknown where the raster holds something. */
typedef Py_ssize_t (*RunFn)(const int32_t *, int, const int32_t *, const int32_t *, int32_t,
                            int32_t, const int8_t *, int8_t *, uint16_t *, Py_ssize_t,
                            Py_ssize_t, int32_t, int32_t, int8_t, int8_t);

static Py_ssize_t recall_run(const int32_t *cells, int bits, const int32_t *xc,
                             const int32_t *yc, int32_t ur, int32_t vr, const int8_t *d,
                             int8_t *o, uint16_t *a, Py_ssize_t c0, Py_ssize_t c1, int32_t now,
                             int32_t oldest, int8_t unk, int8_t fv) {
    const int32_t m = (1 << bits) - 1;
    Py_ssize_t filled = 0;
    for (Py_ssize_t c = c0; c < c1; c++) {
        const int32_t u = ((xc[c] + ur) >> FIX) & m, v = ((yc[c] + vr) >> FIX) & m;
        const int32_t p = cells[((Py_ssize_t)v << bits) | u];
        const int hit = (d[c] == unk) & (p >= oldest);
        o[c] = hit ? fv : o[c];
        a[c] = hit ? (uint16_t)(now - p) : a[c];
        filled += hit;
    }
    return filled;
}

#if defined(__x86_64__) && (defined(__GNUC__) || defined(__clang__))
#include <immintrin.h>
#define SIMD_BUILT 1
/* recall_run eight cells at a time, with AVX2's gather (the unknown cells' lanes only), where
 * the processor has it: the same cells, the same values. */
__attribute__((target("avx2"))) static Py_ssize_t
recall_run_avx2(const int32_t *cells, int bits, const int32_t *xc, const int32_t *yc, int32_t ur,
                int32_t vr, const int8_t *d, int8_t *o, uint16_t *a, Py_ssize_t c0,
                Py_ssize_t c1, int32_t now, int32_t oldest, int8_t unk, int8_t fv) {
    const __m256i m = _mm256_set1_epi32((1 << bits) - 1), vu = _mm256_set1_epi32(ur),
                  vv = _mm256_set1_epi32(vr), before = _mm256_set1_epi32(oldest - 1),
                  vunk = _mm256_set1_epi32(unk), vnow = _mm256_set1_epi32(now);
    /* the low two bytes of each 32-bit lane, packed into the lane's first eight bytes */
    const __m256i narrow = _mm256_setr_epi8(0, 1, 4, 5, 8, 9, 12, 13, -1, -1, -1, -1, -1, -1,
                                            -1, -1, 0, 1, 4, 5, 8, 9, 12, 13, -1, -1, -1, -1,
                                            -1, -1, -1, -1);
    const __m128i vfv = _mm_set1_epi8(fv);
    Py_ssize_t filled = 0, c = c0;
    for (; c + 8 <= c1; c += 8) {
        const __m256i x = _mm256_loadu_si256((const __m256i *)(xc + c)),
                      y = _mm256_loadu_si256((const __m256i *)(yc + c));
        const __m256i u = _mm256_and_si256(_mm256_srai_epi32(_mm256_add_epi32(x, vu), FIX), m),
                      v = _mm256_and_si256(_mm256_srai_epi32(_mm256_add_epi32(y, vv), FIX), m);
        const __m256i at = _mm256_or_si256(_mm256_sll_epi32(v, _mm_cvtsi32_si128(bits)), u);
        const __m256i cell = _mm256_cvtepi8_epi32(_mm_loadl_epi64((const __m128i *)(d + c)));
        const __m256i unknown = _mm256_cmpeq_epi32(cell, vunk);
        const __m256i p =
            _mm256_mask_i32gather_epi32(_mm256_setzero_si256(), (const int *)cells, at, unknown, 4);
        const __m256i hit = _mm256_and_si256(unknown, _mm256_cmpgt_epi32(p, before));
        const int mask = _mm256_movemask_ps(_mm256_castsi256_ps(hit));
        if (!mask) continue;
        filled += __builtin_popcount((unsigned)mask);
        /* the eight ages' low halves (a cast to uint16, as NumPy's), and the hit lanes' masks
         * narrowed alike, blended into out and age where they hit */
        const __m256i ages = _mm256_shuffle_epi8(_mm256_sub_epi32(vnow, p), narrow);
        const __m256i hits = _mm256_shuffle_epi8(hit, narrow);
        const __m128i age16 = _mm256_castsi256_si128(_mm256_permute4x64_epi64(ages, 0x08));
        const __m128i hit16 = _mm256_castsi256_si128(_mm256_permute4x64_epi64(hits, 0x08));
        __m128i *at_a = (__m128i *)(a + c);
        _mm_storeu_si128(at_a, _mm_blendv_epi8(_mm_loadu_si128(at_a), age16, hit16));
        const __m128i hit8 = _mm_packs_epi16(hit16, hit16); /* (all ones or zeros: exact) */
        const __m128i o8 = _mm_loadl_epi64((const __m128i *)(o + c));
        _mm_storel_epi64((__m128i *)(o + c), _mm_blendv_epi8(o8, vfv, hit8));
    }
    return filled + recall_run(cells, bits, xc, yc, ur, vr, d, o, a, c, c1, now, oldest, unk, fv);
}

/* learn_row eight cells at a time: their raster cells found in AVX2, the free ones written. */
__attribute__((target("avx2"))) static void
learn_row_avx2(int32_t *cells, int32_t *blocks, int bits, const int8_t *data, Py_ssize_t w,
               const int32_t *xc, const int32_t *yc, const int32_t *xr, const int32_t *yr,
               Py_ssize_t r, int32_t now, int8_t fv) {
    const int8_t *d = data + r * w;
    const int32_t ur = xr[r], vr = yr[r];
    const __m256i m = _mm256_set1_epi32((1 << bits) - 1), vu = _mm256_set1_epi32(ur),
                  vv = _mm256_set1_epi32(vr), vfree = _mm256_set1_epi32(fv);
    const __m128i shift = _mm_cvtsi32_si128(bits);
    Py_ssize_t c = 0, last = -1;
    for (; c + 8 <= w; c += 8) {
        const __m256i cell = _mm256_cvtepi8_epi32(_mm_loadl_epi64((const __m128i *)(d + c)));
        int mask = _mm256_movemask_ps(_mm256_castsi256_ps(_mm256_cmpeq_epi32(cell, vfree)));
        if (!mask) continue;
        const __m256i x = _mm256_loadu_si256((const __m256i *)(xc + c)),
                      y = _mm256_loadu_si256((const __m256i *)(yc + c));
        const __m256i u = _mm256_and_si256(_mm256_srai_epi32(_mm256_add_epi32(x, vu), FIX), m),
                      v = _mm256_and_si256(_mm256_srai_epi32(_mm256_add_epi32(y, vv), FIX), m);
        int32_t at[8], cu[8], cv[8];
        _mm256_storeu_si256((__m256i *)at, _mm256_or_si256(_mm256_sll_epi32(v, shift), u));
        _mm256_storeu_si256((__m256i *)cu, u);
        _mm256_storeu_si256((__m256i *)cv, v);
        for (; mask; mask &= mask - 1) {
            const int k = __builtin_ctz((unsigned)mask);
            cells[at[k]] = now;
            mark_block(blocks, bits, cu[k], cv[k], now, &last);
        }
    }
    for (; c < w; c++)
        if (d[c] == fv) learn_cell(cells, blocks, bits, xc, yc, ur, vr, c, now, &last);
}
#else
#define SIMD_BUILT 0
#endif

/* recall_run_avx2 and learn_row_avx2 where the processor has AVX2 */
static RunFn recall_run_simd = recall_run;
static LearnFn learn_row_simd = learn_row;
static int simd = 0;

/* recall((cells, blocks, bits), (data, out, age, w, h), (xc, yc, xr, yr), now, keep,
 * (unknown, free), learn): out and age of every grid cell (data: the scan's grid, int8, h rows
 * of w; out: int8; age: uint16), an unknown cell filled as free where its raster cell was seen
 * free within keep of now; then, if learn, the grid's free cells remembered (now). Returns how
 * many cells were filled.
 *
 * The two in one pass: row r is learnt once row r + 2 is recalled. Two cells whose centres
 * fall in one raster cell are less than a diagonal apart, so no row recalled after that reads
 * a raster cell this scan wrote: the same as recalling the whole grid, then learning it. */
static PyObject *recall(PyObject *self, PyObject *args) {
    PyObject *o_cells, *o_blocks, *o_data, *o_out, *o_age, *o_xc, *o_yc, *o_xr, *o_yr;
    int bits, unknown, fr, learn;
    Py_ssize_t w, h;
    long long now, keep;
    (void)self;
    if (!PyArg_ParseTuple(args, "(OOi)(OOOnn)(OOOO)LL(ii)p", &o_cells, &o_blocks, &bits,
                          &o_data, &o_out, &o_age, &w, &h, &o_xc, &o_yc, &o_xr, &o_yr, &now,
                          &keep, &unknown, &fr, &learn))
        return NULL;
    if (!check_bits(bits) || !check_grid(w, h)) return NULL;
    Buffers bs = {.n = 0};
    const Py_ssize_t side = (Py_ssize_t)1 << bits, bside = side >> BLOCK_BITS;
    const int32_t *xc, *yc, *xr, *yr;
    int32_t *cells, *blocks;
    const int8_t *data;
    int8_t *out;
    uint16_t *age;
    if (!(xc = take(&bs, o_xc, w, 4, 0, "xc")) || !(yc = take(&bs, o_yc, w, 4, 0, "yc")) ||
        !(xr = take(&bs, o_xr, h, 4, 0, "xr")) || !(yr = take(&bs, o_yr, h, 4, 0, "yr")) ||
        !(cells = take(&bs, o_cells, side * side, 4, 1, "cells")) ||
        !(blocks = take(&bs, o_blocks, bside * bside, 4, 1, "blocks")) ||
        !(data = take(&bs, o_data, w * h, 1, 0, "data")) ||
        !(out = take(&bs, o_out, w * h, 1, 1, "out")) ||
        !(age = take(&bs, o_age, w * h, 2, 1, "age"))) {
        release(&bs);
        return NULL;
    }
    const int32_t t_now = (int32_t)now, oldest = (int32_t)(now - keep);
    const int8_t unk = (int8_t)unknown, fv = (int8_t)fr;
    const RunFn run = simd ? recall_run_simd : recall_run;
    const LearnFn learn_one = simd ? learn_row_simd : learn_row;
    Py_ssize_t filled = 0;
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t r0 = 0; r0 < h; r0 += TILE) { /* a band of TILE rows at a time */
        const Py_ssize_t r1 = (r0 + TILE < h ? r0 + TILE : h) - 1;
        char fresh[MAX_SIDE / TILE + 1];
        for (Py_ssize_t t = 0, c0 = 0; c0 < w; t++, c0 += TILE) {
            const Py_ssize_t c1 = (c0 + TILE < w ? c0 + TILE : w) - 1;
            fresh[t] = (char)tile_fresh(blocks, bits, xc, yc, xr, yr, r0, r1, c0, c1, oldest);
        }
        for (Py_ssize_t r = r0; r <= r1; r++) {
            const Py_ssize_t row = r * w;
            const int8_t *d = data + row;
            int8_t *o = out + row;
            uint16_t *a = age + row;
            /* first the row as the scan left it (a loop the compiler vectorizes)... */
            memcpy(o, d, (size_t)w);
            for (Py_ssize_t c = 0; c < w; c++) a[c] = d[c] == unk ? 0xFFFF : 0;
            /* ...then the unknown cells of each run of tiles whose raster may hold something */
            const int32_t ur = xr[r], vr = yr[r];
            for (Py_ssize_t t = 0, c0 = 0; c0 < w;) {
                const char f = fresh[t];
                Py_ssize_t c1 = c0;
                for (; c1 < w && fresh[t] == f; t++) c1 += TILE;
                if (c1 > w) c1 = w;
                if (f)
                    filled += run(cells, bits, xc, yc, ur, vr, d, o, a, c0, c1, t_now, oldest,
                                  unk, fv);
                c0 = c1;
            }
            if (learn && r >= 2)
                learn_one(cells, blocks, bits, data, w, xc, yc, xr, yr, r - 2, t_now, fv);
        }
    }
    for (Py_ssize_t r = h > 2 ? h - 2 : 0; learn && r < h; r++)
        learn_one(cells, blocks, bits, data, w, xc, yc, xr, yr, r, t_now, fv);
    Py_END_ALLOW_THREADS
    release(&bs);
    return PyLong_FromSsize_t(filled);
}

/* The grid cell holding a point (grid frame, metres), or -1 outside the grid: as
 * Memory._cells_of computes it. */
static inline Py_ssize_t cell_of(double gx, double gy, Py_ssize_t w, Py_ssize_t h, double res) {
    /* floor(t) is in 0 .. w - 1 exactly when t is in [0, w), and then it is t truncated */
    const double u = (double)w / 2 + gx / res, v = (double)h / 2 + gy / res;
    if (!(u >= 0 && u < (double)w && v >= 0 && v < (double)h)) return -1;
    return (Py_ssize_t)v * w + (Py_ssize_t)u;
}

/* points((px, py, pt), (hx, hy), (data, out, age, w, h), (npx, npy, npt), (x, y, c, s), res,
 * now, keep, (free, occupied)): the remembered obstacle points (odometry frame: px, py; seen
 * at pt) and this scan's hits (grid frame: hx, hy), against the grid at pose (x, y, yaw: c =
 * cos yaw, s = sin yaw), as Memory.apply's NumPy path does it. A fresh point whose cell the
 * grid shows neither free nor occupied is kept, and shown occupied in out (age: how long ago
 * it was seen); a hit in a cell the grid marks occupied, or outside the grid, becomes a point.
 * The kept points, then the new ones, are written to npx, npy, npt (room for len(px) +
 * len(hx)). Returns (how many were written, how many cells the points newly marked). */
static PyObject *points(PyObject *self, PyObject *args) {
    PyObject *o_px, *o_py, *o_pt, *o_hx, *o_hy, *o_data, *o_out, *o_age, *o_npx, *o_npy, *o_npt;
    Py_ssize_t w, h;
    double res, x, y, c, s;
    long long now, keep;
    int fr, occ;
    (void)self;
    if (!PyArg_ParseTuple(args, "(OOO)(OO)(OOOnn)(OOO)(dddd)dLL(ii)", &o_px, &o_py, &o_pt,
                          &o_hx, &o_hy, &o_data, &o_out, &o_age, &w, &h, &o_npx, &o_npy, &o_npt,
                          &x, &y, &c, &s, &res, &now, &keep, &fr, &occ))
        return NULL;
    if (!check_grid(w, h)) return NULL;
    Buffers bs = {.n = 0};
    const double *px, *py, *hx, *hy;
    double *npx, *npy;
    const int64_t *pt;
    int64_t *npt;
    const int8_t *data;
    int8_t *out;
    uint16_t *age;
    Py_ssize_t n = PyObject_Length(o_px), k = PyObject_Length(o_hx);
    if (n < 0 || k < 0) return NULL;
    if (!(px = take(&bs, o_px, n, 8, 0, "px")) || !(py = take(&bs, o_py, n, 8, 0, "py")) ||
        !(pt = take(&bs, o_pt, n, 8, 0, "pt")) || !(hx = take(&bs, o_hx, k, 8, 0, "hx")) ||
        !(hy = take(&bs, o_hy, k, 8, 0, "hy")) ||
        !(data = take(&bs, o_data, w * h, 1, 0, "data")) ||
        !(out = take(&bs, o_out, w * h, 1, 1, "out")) ||
        !(age = take(&bs, o_age, w * h, 2, 1, "age")) ||
        !(npx = take(&bs, o_npx, n + k, 8, 1, "npx")) ||
        !(npy = take(&bs, o_npy, n + k, 8, 1, "npy")) ||
        !(npt = take(&bs, o_npt, n + k, 8, 1, "npt"))) {
        release(&bs);
        return NULL;
    }
    const int8_t fv = (int8_t)fr, ov = (int8_t)occ;
    const int64_t oldest = now - keep;
    Py_ssize_t kept = 0, marked = 0;
    Py_ssize_t *cell = PyMem_Malloc((size_t)(n ? n : 1) * sizeof(Py_ssize_t)); /* kept's */
    if (!cell) {
        release(&bs);
        return PyErr_NoMemory();
    }
    Py_BEGIN_ALLOW_THREADS
    /* The points first: which stay, and how many cells they newly mark, judged on out as the
     * scan and the raster left it (NumPy reads out[at] before it writes any). */
    for (Py_ssize_t i = 0; i < n; i++) {
        if (pt[i] < oldest) continue;
        const double dx = px[i] - x, dy = py[i] - y;
        const Py_ssize_t at = cell_of(c * dx + s * dy, c * dy - s * dx, w, h, res);
        if (at >= 0) {
            if (data[at] == fv || data[at] == ov) continue; /* the scan measured the cell */
            marked += out[at] != ov;
        }
        npx[kept] = px[i];
        npy[kept] = py[i];
        npt[kept] = pt[i];
        cell[kept++] = at;
    }
    for (Py_ssize_t i = 0; i < kept; i++) { /* then shown */
        if (cell[i] >= 0) {
            out[cell[i]] = ov;
            age[cell[i]] = (uint16_t)(now - npt[i]);
        }
    }
    for (Py_ssize_t j = 0; j < k; j++) { /* this scan's hits, in the odometry frame */
        const Py_ssize_t at = cell_of(hx[j], hy[j], w, h, res);
        if (at >= 0 && data[at] != ov) continue;
        npx[kept] = x + c * hx[j] - s * hy[j];
        npy[kept] = y + s * hx[j] + c * hy[j];
        npt[kept] = now;
        kept++;
    }
    Py_END_ALLOW_THREADS
    PyMem_Free(cell);
    release(&bs);
    return Py_BuildValue("nn", kept, marked);
}

/* axes((xc, yc, xr, yr), bx, by, c, s): where the grid's cell centres fall in the raster, in
 * fixed point, by column and by row, as Memory._axes computes them with NumPy (the same
 * operations in the same order): xc[i] = floor((bx + c * col_i) * 2**16), yc[i] with by and
 * s, xr[j] = floor(-s * row_j * 2**16), yr[j] with c, where col_i = i + 0.5 - w / 2 (w =
 * len(xc)) and row_j likewise (h = len(xr)). */
static PyObject *axes(PyObject *self, PyObject *args) {
    PyObject *o_xc, *o_yc, *o_xr, *o_yr;
    double bx, by, c, s;
    (void)self;
    if (!PyArg_ParseTuple(args, "(OOOO)dddd", &o_xc, &o_yc, &o_xr, &o_yr, &bx, &by, &c, &s))
        return NULL;
    const Py_ssize_t w = PyObject_Length(o_xc), h = PyObject_Length(o_xr);
    if (w < 0 || h < 0) return NULL;
    if (!check_grid(w, h)) return NULL;
    Buffers bs = {.n = 0};
    int32_t *xc, *yc, *xr, *yr;
    if (!(xc = take(&bs, o_xc, w, 4, 1, "xc")) || !(yc = take(&bs, o_yc, w, 4, 1, "yc")) ||
        !(xr = take(&bs, o_xr, h, 4, 1, "xr")) || !(yr = take(&bs, o_yr, h, 4, 1, "yr"))) {
        release(&bs);
        return NULL;
    }
    const double one = (double)(1 << FIX), ns = -s;
    for (Py_ssize_t i = 0; i < w; i++) {
        const double col = ((double)i + 0.5) - (double)w / 2;
        xc[i] = (int32_t)floor((bx + c * col) * one);
        yc[i] = (int32_t)floor((by + s * col) * one);
    }
    for (Py_ssize_t j = 0; j < h; j++) {
        const double row = ((double)j + 0.5) - (double)h / 2;
        xr[j] = (int32_t)floor(ns * row * one);
        yr[j] = (int32_t)floor(c * row * one);
    }
    release(&bs);
    Py_RETURN_NONE;
}

/* use_simd(on): run the AVX2 loop (where built and the processor has it) or the plain one;
 * returns whether the AVX2 loop runs now. For the tests (both loops, one answer) and the
 * benchmark; the module starts with AVX2 wherever it can. */
static PyObject *use_simd(PyObject *self, PyObject *arg) {
    (void)self;
    const int on = PyObject_IsTrue(arg);
    if (on < 0) return NULL;
    simd = on && recall_run_simd != recall_run;
    return PyBool_FromLong(simd);
}

static PyMethodDef methods[] = {
    {"recall", recall, METH_VARARGS, "The grid with what the raster remembers filled in."},
    {"axes", axes, METH_VARARGS, "Where the grid's cell centres fall in the raster."},
    {"use_simd", use_simd, METH_O, "Run the AVX2 loop (True, where it can) or the plain one."},
    {"points", points, METH_VARARGS, "The obstacle points shown, kept and added."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_memory_kernel",
    "The memory's per-cell loops, compiled (mapper_service/memory.py).", -1, methods,
    NULL, NULL, NULL, NULL,
};

PyMODINIT_FUNC PyInit__memory_kernel(void) {
#if SIMD_BUILT
    __builtin_cpu_init();
    if (__builtin_cpu_supports("avx2")) {
        recall_run_simd = recall_run_avx2;
        learn_row_simd = learn_row_avx2;
    }
#endif
    simd = recall_run_simd != recall_run;
    PyObject *mod = PyModule_Create(&module);
    if (mod && (PyModule_AddIntConstant(mod, "BLOCK_BITS", BLOCK_BITS) < 0 ||
                PyModule_AddIntConstant(mod, "FIX", FIX) < 0)) {
        Py_DECREF(mod);
        return NULL;
    }
    return mod;
}
