/* The knowledge base's inner loops (eqs. 4-6 of the paper over the 16 corners of one
 * grid cell), loaded with ctypes by kb/knowledge_base.py. Optional: without it the same
 * arithmetic runs in numpy, and tests/test_kb_knowledge_base.py checks that the two
 * agree. Plain C, no Python API: the build only needs a C compiler. */
#include <math.h>
#include <stdint.h>

/* The 16 corner offsets (0/1 per axis), in the order of itertools.product. */
static const double CORNER[16][4] = {
    {0, 0, 0, 0}, {0, 0, 0, 1}, {0, 0, 1, 0}, {0, 0, 1, 1}, {0, 1, 0, 0}, {0, 1, 0, 1}, {0, 1, 1, 0}, {0, 1, 1, 1},
    {1, 0, 0, 0}, {1, 0, 0, 1}, {1, 0, 1, 0}, {1, 0, 1, 1}, {1, 1, 0, 0}, {1, 1, 0, 1}, {1, 1, 1, 0}, {1, 1, 1, 1}};

/* Eq. (4): w = 1 - k |frac - corner| with k = grid constant / d_max, clipped at 0. */
static double weight(const double *frac, int i, double k) {
    double d = 0.0;
    for (int j = 0; j < 4; j++) {
        double t = frac[j] - CORNER[i][j];
        d += t * t;
    }
    double w = 1.0 - k * sqrt(d);
    return w > 0.0 ? w : 0.0;
}

/* Eq. (5) over the corners holding data. rows: n x ncols, the control words in the first
 * 3 columns. Writes out[3], w[16] and used[16]; returns 1, or 0 if no corner contributes. */
int kb_recall(const double *rows, int64_t ncols, const uint8_t *valid, const int64_t *offsets, int64_t base,
              const double *frac, double k, double *out, double *w, uint8_t *used) {
    double s0 = 0.0, s1 = 0.0, s2 = 0.0, den = 0.0;
    for (int i = 0; i < 16; i++) {
        int64_t n = base + offsets[i];
        w[i] = weight(frac, i, k);
        used[i] = valid[n] && w[i] > 0.0;
        if (used[i]) {
            const double *r = rows + n * ncols;
            s0 += w[i] * r[0];
            s1 += w[i] * r[1];
            s2 += w[i] * r[2];
            den += w[i];
        }
    }
    if (den <= 0.0) return 0;
    out[0] = s0 / den;
    out[1] = s1 / den;
    out[2] = s2 / den;
    return 1;
}

/* 4.3 and eq. (6): corners without data take target[0..ncols); corners with data move
 * toward it by their weight if relearn. counts: n x 2 (updates, initialisations).
 * Writes w[16]; returns the number of support points changed. */
int kb_learn(double *rows, int64_t ncols, uint8_t *valid, int64_t *counts, const int64_t *offsets, int64_t base,
             const double *frac, double k, const double *target, int relearn, double *w) {
    int changed = 0;
    for (int i = 0; i < 16; i++) {
        int64_t n = base + offsets[i];
        double *r = rows + n * ncols;
        w[i] = weight(frac, i, k);
        if (!valid[n]) {
            for (int j = 0; j < ncols; j++) r[j] = target[j];
            valid[n] = 1;
            counts[2 * n + 1] += 1;
            changed++;
        } else if (relearn && w[i] > 0.0) {
            for (int j = 0; j < ncols; j++) r[j] += w[i] * (target[j] - r[j]);
            counts[2 * n] += 1;
            changed++;
        }
    }
    return changed;
}
