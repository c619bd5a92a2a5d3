/* The compiled kernels of mocapskin: skinning (LBS, DQBS, CoR), frame bounds, the AMC scanner,
 * the fixed-point text formatter and the centres of rotation. Loaded with ctypes by
 * skinning/_native/__init__.py, which builds this file once per machine and splits the work over
 * threads (every function takes a range of vertices, frames or rows; ctypes releases the GIL).
 *
 * Floating point is plain IEEE: built without -ffast-math and with -ffp-contract=off, so a
 * vectorised loop body and its scalar remainder round alike. A frame's result therefore does not
 * depend on where it sits in its chunk, nor a vertex's on the thread split, nor either on the
 * CPU's vector width. Only the reductions of cor_vertex_centres are vectorised by reassociation
 * (omp simd), which is fixed per build and the same for every vertex.
 *
 * Layout of the skinning kernels (measured earlier, see skinning/_kernels.py): per vertex, the
 * work is vectorised over frames; joint tables are frames-last, (J, C, F); results go to a block
 * buffer (F, BLOCK, 3) copied out frame by frame as contiguous runs.
 */
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#define BLOCK 128
#define R restrict

typedef int64_t i64;

/* ------------------------------------------------------------------------------- skinning */

/* acc[c*F + f] = sum_k w_vk table[j_vk, c, f] over C components; a weight-0 slot after the
 * first adds nothing and is skipped. */
static inline void blend_plain(const float *R table, const int32_t *R joints, const float *R weights, i64 K,
                               i64 v, i64 C, i64 F, float *R acc) {
    const float *t = table + (i64)joints[v * K] * C * F;
    float w = weights[v * K];
    for (i64 i = 0; i < C * F; i++) acc[i] = w * t[i];
    for (i64 k = 1; k < K; k++) {
        w = weights[v * K + k];
        if (w == 0.0f) continue;
        t = table + (i64)joints[v * K + k] * C * F;
        for (i64 i = 0; i < C * F; i++) acc[i] += w * t[i];
    }
}

/* s[f] = w where the quaternion rows t[0..3] (stride F) lie in the hemisphere of a[0..3]'s, else
 * -w (Blender's rule: each influence's quaternion against the running sum's). */
static inline void hemisphere_signs(float *R s, const float *R a, const float *R t, float w, i64 F) {
    for (i64 f = 0; f < F; f++) {
        float dot = a[f] * t[f] + a[F + f] * t[F + f] + a[2 * F + f] * t[2 * F + f] + a[3 * F + f] * t[3 * F + f];
        s[f] = dot >= 0.0f ? w : -w;
    }
}

/* acc gets the weighted sum of the C table rows, each influence's flipped by the sign that puts
 * its quaternion (rows 0..3) in the hemisphere of the running sum's; row `scratch` holds the
 * signed weights. */
static inline void blend_running(const float *R table, const int32_t *R joints, const float *R weights, i64 K,
                                 i64 v, i64 C, i64 F, float *R acc, i64 scratch) {
    const float *t = table + (i64)joints[v * K] * C * F;
    float w = weights[v * K];
    for (i64 i = 0; i < C * F; i++) acc[i] = w * t[i];
    float *R s = acc + scratch * F;
    for (i64 k = 1; k < K; k++) {
        w = weights[v * K + k];
        if (w == 0.0f) continue;
        t = table + (i64)joints[v * K + k] * C * F;
        hemisphere_signs(s, acc, t, w, F);
        for (i64 c = 0; c < C; c++) {
            float *a = acc + c * F;
            const float *tc = t + c * F;
            for (i64 f = 0; f < F; f++) a[f] += s[f] * tc[f];
        }
    }
}

static inline void store(float *R out, const float *R buf, i64 V, i64 F, i64 v0, i64 v1) {
    for (i64 f = 0; f < F; f++) memcpy(out + (f * V + v0) * 3, buf + f * BLOCK * 3, (size_t)(v1 - v0) * 3 * sizeof(float));
}

/* The per-thread buffers of a skinning kernel: the blend (rows x F) and the block buffers of
 * points and (when normals are skinned) normals, (F, BLOCK, 3) each. */
typedef struct { float *acc, *buf, *nbuf; } Scratch;

static int scratch_open(Scratch *s, i64 rows, i64 F, int normals) {
    s->acc = malloc(sizeof(float) * rows * F);
    s->buf = malloc(sizeof(float) * F * BLOCK * 3);
    s->nbuf = normals ? malloc(sizeof(float) * F * BLOCK * 3) : NULL;
    return s->acc && s->buf && (!normals || s->nbuf) ? 0 : -1;
}

static int scratch_close(Scratch *s, int code) {
    free(s->acc); free(s->buf); free(s->nbuf);
    return code;
}

/* Copy the block [b0, b1) of points (and normals) out, frame by frame as contiguous runs. */
static void scratch_store(const Scratch *s, float *R out, float *R out_n, i64 V, i64 F, i64 b0, i64 b1) {
    store(out, s->buf, V, F, b0, b1);
    if (s->nbuf) store(out_n, s->nbuf, V, F, b0, b1);
}

/* One skinning call: the inputs every method shares (centres only for CoR; normals optional;
 * running_sum: Blender's per-vertex sign rule, for a method that blends for itself). */
typedef struct {
    const float *rest, *rnorm, *centres;
    const int32_t *joints;
    const float *weights, *table;
    i64 V, K, F;
    int running_sum;
} Job;

/* The per-vertex part of a method: from the blend in acc (rows x F), the vertex's points into o
 * and, when normals are skinned, its normals into n; o and n step by BLOCK * 3 per frame. */
typedef void (*VertexFn)(const Job *job, i64 v, float *R acc, float *R o, float *R n);

/* The loop every method shares: per thread its scratch (`rows` rows of F), vertices [v0, v1) in
 * blocks of BLOCK, the blend of C table rows per vertex (signed by the running sum when
 * running_sum, with row C as scratch; C = 0: the method blends for itself), the method's
 * per-vertex part, each block copied out. Inlined with the method's function, so each method is
 * one straight loop. */
static inline __attribute__((always_inline)) int run_blocks(const Job *job, i64 C, int running_sum, i64 rows,
                                                            VertexFn vertex, float *R out, float *R out_n,
                                                            i64 v0, i64 v1) {
    Scratch sc;
    const i64 F = job->F;
    if (scratch_open(&sc, rows, F, job->rnorm != NULL)) return scratch_close(&sc, -1);
    for (i64 b0 = v0; b0 < v1; b0 += BLOCK) {
        i64 b1 = b0 + BLOCK < v1 ? b0 + BLOCK : v1;
        for (i64 v = b0; v < b1; v++) {
            if (C && running_sum) blend_running(job->table, job->joints, job->weights, job->K, v, C, F, sc.acc, C);
            else if (C) blend_plain(job->table, job->joints, job->weights, job->K, v, C, F, sc.acc);
            vertex(job, v, sc.acc, sc.buf + (v - b0) * 3, sc.nbuf ? sc.nbuf + (v - b0) * 3 : NULL);
        }
        scratch_store(&sc, out, out_n, job->V, F, b0, b1);
    }
    return scratch_close(&sc, 0);
}

/* LBS: the blended row-major 3x4 applied to [rest_v, 1]; normals by the cofactor of the blended
 * 3x3, normalised. */
static inline void lbs_vertex(const Job *job, i64 v, float *R acc, float *R o, float *R q) {
    const i64 F = job->F;
    const float x = job->rest[3 * v], y = job->rest[3 * v + 1], z = job->rest[3 * v + 2];
    const float *R m0 = acc, *R m1 = acc + F, *R m2 = acc + 2 * F, *R m3 = acc + 3 * F,
                *R m4 = acc + 4 * F, *R m5 = acc + 5 * F, *R m6 = acc + 6 * F, *R m7 = acc + 7 * F,
                *R m8 = acc + 8 * F, *R m9 = acc + 9 * F, *R m10 = acc + 10 * F, *R m11 = acc + 11 * F;
    for (i64 f = 0; f < F; f++) {
        o[f * BLOCK * 3] = m0[f] * x + m1[f] * y + m2[f] * z + m3[f];
        o[f * BLOCK * 3 + 1] = m4[f] * x + m5[f] * y + m6[f] * z + m7[f];
        o[f * BLOCK * 3 + 2] = m8[f] * x + m9[f] * y + m10[f] * z + m11[f];
    }
    if (!q) return;
    const float nx = job->rnorm[3 * v], ny = job->rnorm[3 * v + 1], nz = job->rnorm[3 * v + 2];
    for (i64 f = 0; f < F; f++) {
        /* columns c0 = (m0, m4, m8), c1, c2: cof(M) n = n0 c1 x c2 + n1 c2 x c0 + n2 c0 x c1 */
        float ox = nx * (m5[f] * m10[f] - m9[f] * m6[f]) + ny * (m6[f] * m8[f] - m10[f] * m4[f])
                   + nz * (m4[f] * m9[f] - m8[f] * m5[f]);
        float oy = nx * (m9[f] * m2[f] - m1[f] * m10[f]) + ny * (m10[f] * m0[f] - m2[f] * m8[f])
                   + nz * (m8[f] * m1[f] - m0[f] * m9[f]);
        float oz = nx * (m1[f] * m6[f] - m5[f] * m2[f]) + ny * (m2[f] * m4[f] - m6[f] * m0[f])
                   + nz * (m0[f] * m5[f] - m4[f] * m1[f]);
        float len = sqrtf(ox * ox + oy * oy + oz * oz);
        float inv = 1.0f / (len > 1e-30f ? len : 1e-30f);
        q[f * BLOCK * 3] = ox * inv;
        q[f * BLOCK * 3 + 1] = oy * inv;
        q[f * BLOCK * 3 + 2] = oz * inv;
    }
}

/* DQBS: the blend divided by its real part's norm; the point by
 * p' = p + 2 u x (u x p + w p) + 2 (w_r v_d - w_d v_r + v_r x v_d), the normal by the rotation. */
static inline void dqbs_vertex(const Job *job, i64 v, float *R acc, float *R o, float *R q) {
    const i64 F = job->F;
    float *R inv = acc + 8 * F;                 /* row 8: 1 / |real part| */
    for (i64 f = 0; f < F; f++)
        inv[f] = 1.0f / sqrtf(acc[f] * acc[f] + acc[F + f] * acc[F + f] + acc[2 * F + f] * acc[2 * F + f]
                              + acc[3 * F + f] * acc[3 * F + f]);
    for (i64 c = 0; c < 8; c++) {
        float *R a = acc + c * F;
        for (i64 f = 0; f < F; f++) a[f] *= inv[f];
    }
    const float *R a0 = acc, *R a1 = acc + F, *R a2 = acc + 2 * F, *R a3 = acc + 3 * F,
                *R a4 = acc + 4 * F, *R a5 = acc + 5 * F, *R a6 = acc + 6 * F, *R a7 = acc + 7 * F;
    const float x = job->rest[3 * v], y = job->rest[3 * v + 1], z = job->rest[3 * v + 2];
    for (i64 f = 0; f < F; f++) {
        float rw = a0[f], rx = a1[f], ry = a2[f], rz = a3[f];
        float dw = a4[f], dx = a5[f], dy = a6[f], dz = a7[f];
        float cx = ry * z - rz * y + rw * x, cy = rz * x - rx * z + rw * y, cz = rx * y - ry * x + rw * z;
        o[f * BLOCK * 3] = x + 2.0f * (ry * cz - rz * cy + rw * dx - dw * rx + ry * dz - rz * dy);
        o[f * BLOCK * 3 + 1] = y + 2.0f * (rz * cx - rx * cz + rw * dy - dw * ry + rz * dx - rx * dz);
        o[f * BLOCK * 3 + 2] = z + 2.0f * (rx * cy - ry * cx + rw * dz - dw * rz + rx * dy - ry * dx);
    }
    if (!q) return;
    const float nx = job->rnorm[3 * v], ny = job->rnorm[3 * v + 1], nz = job->rnorm[3 * v + 2];
    for (i64 f = 0; f < F; f++) {
        float rw = a0[f], rx = a1[f], ry = a2[f], rz = a3[f];
        float cx = ry * nz - rz * ny + rw * nx, cy = rz * nx - rx * nz + rw * ny, cz = rx * ny - ry * nx + rw * nz;
        q[f * BLOCK * 3] = nx + 2.0f * (ry * cz - rz * cy);
        q[f * BLOCK * 3 + 1] = ny + 2.0f * (rz * cx - rx * cz);
        q[f * BLOCK * 3 + 2] = nz + 2.0f * (rx * cy - ry * cx);
    }
}

/* (x, y, z) turned by the quaternion (qw, qx, qy, qz), not normalised:
 * v + 2 / |q|^2 (w t + u x t), t = u x v. */
#define COR_ROTATE(qw, qx, qy, qz, x, y, z, ox, oy, oz)                                                   \
    do {                                                                                                \
        float s_ = 2.0f / (qw * qw + qx * qx + qy * qy + qz * qz);                                      \
        float tx_ = qy * z - qz * y, ty_ = qz * x - qx * z, tz_ = qx * y - qy * x;                       \
        ox = x + s_ * (qw * tx_ + qy * tz_ - qz * ty_);                                                  \
        oy = y + s_ * (qw * ty_ + qz * tx_ - qx * tz_);                                                  \
        oz = z + s_ * (qw * tz_ + qx * ty_ - qy * tx_);                                                  \
    } while (0)

/* CoR: v' = R (v - p*) + sum_k w_k T_k [p*, 1], R from the blended quaternion; normals by R. It
 * blends for itself: per influence the centre's transform T_k p* (rows 0..2: three rows where
 * the 3x4 blend needs twelve) and the quaternion (rows 3..6, signed by the running sum when
 * job->running_sum, row 7 the signed weights). */
static inline void cor_vertex(const Job *job, i64 v, float *R acc, float *R o, float *R n) {
    const i64 F = job->F, K = job->K;
    float *R u0 = acc, *R u1 = acc + F, *R u2 = acc + 2 * F;
    float *R q0 = acc + 3 * F, *R q1 = acc + 4 * F, *R q2 = acc + 5 * F, *R q3 = acc + 6 * F, *R s = acc + 7 * F;
    const float *c = job->centres + 3 * v, *p = job->rest + 3 * v;
    const float cx = c[0], cy = c[1], cz = c[2], dx = p[0] - cx, dy = p[1] - cy, dz = p[2] - cz;
    for (i64 i = 0; i < 7 * F; i++) acc[i] = 0.0f;      /* (0 + x is x: the sums are those of the blend) */
    for (i64 k = 0; k < K; k++) {
        const float w = job->weights[v * K + k];
        if (k > 0 && w == 0.0f) continue;
        const float *R t = job->table + (i64)job->joints[v * K + k] * 16 * F;
        const float *R m0 = t, *R m1 = t + F, *R m2 = t + 2 * F, *R m3 = t + 3 * F, *R m4 = t + 4 * F,
                    *R m5 = t + 5 * F, *R m6 = t + 6 * F, *R m7 = t + 7 * F, *R m8 = t + 8 * F,
                    *R m9 = t + 9 * F, *R m10 = t + 10 * F, *R m11 = t + 11 * F;
        const float *R t0 = t + 12 * F, *R t1 = t + 13 * F, *R t2 = t + 14 * F, *R t3 = t + 15 * F;
        for (i64 f = 0; f < F; f++) {
            u0[f] += w * (m0[f] * cx + m1[f] * cy + m2[f] * cz + m3[f]);
            u1[f] += w * (m4[f] * cx + m5[f] * cy + m6[f] * cz + m7[f]);
            u2[f] += w * (m8[f] * cx + m9[f] * cy + m10[f] * cz + m11[f]);
        }
        if (job->running_sum) {
            hemisphere_signs(s, q0, t0, w, F);
            for (i64 f = 0; f < F; f++) {
                q0[f] += s[f] * t0[f]; q1[f] += s[f] * t1[f]; q2[f] += s[f] * t2[f]; q3[f] += s[f] * t3[f];
            }
        } else {
            for (i64 f = 0; f < F; f++) {
                q0[f] += w * t0[f]; q1[f] += w * t1[f]; q2[f] += w * t2[f]; q3[f] += w * t3[f];
            }
        }
    }
    for (i64 f = 0; f < F; f++) {
        float qw = q0[f], qx = q1[f], qy = q2[f], qz = q3[f], rx, ry, rz;
        COR_ROTATE(qw, qx, qy, qz, dx, dy, dz, rx, ry, rz);
        o[f * BLOCK * 3] = rx + u0[f];
        o[f * BLOCK * 3 + 1] = ry + u1[f];
        o[f * BLOCK * 3 + 2] = rz + u2[f];
    }
    if (!n) return;
    const float nx = job->rnorm[3 * v], ny = job->rnorm[3 * v + 1], nz = job->rnorm[3 * v + 2];
    for (i64 f = 0; f < F; f++) {
        float qw = q0[f], qx = q1[f], qy = q2[f], qz = q3[f], rx, ry, rz;
        COR_ROTATE(qw, qx, qy, qz, nx, ny, nz, rx, ry, rz);
        n[f * BLOCK * 3] = rx;
        n[f * BLOCK * 3 + 1] = ry;
        n[f * BLOCK * 3 + 2] = rz;
    }
}

/* The exported kernels (vertices [v0, v1); out and out_n (F, V, 3); rnorm and out_n may be NULL).
 * LBS: table (J, 12, F) row-major 3x4. DQBS: table (J, 8, F) = (real wxyz, dual wxyz). CoR: table
 * (J, 16, F) = (row-major 3x4, quaternion wxyz), centres (V, 3). running_sum: Blender's
 * per-vertex sign rule, else the table's signs are used as they are. */
int lbs(const float *R rest, const float *R rnorm, const int32_t *R joints, const float *R weights, i64 V, i64 K,
        const float *R table, i64 F, float *R out, float *R out_n, i64 v0, i64 v1) {
    const Job job = {rest, rnorm, NULL, joints, weights, table, V, K, F, 0};
    return run_blocks(&job, 12, 0, 13, lbs_vertex, out, out_n, v0, v1);
}

int dqbs(const float *R rest, const float *R rnorm, const int32_t *R joints, const float *R weights, i64 V, i64 K,
         const float *R table, i64 F, float *R out, float *R out_n, int running_sum, i64 v0, i64 v1) {
    const Job job = {rest, rnorm, NULL, joints, weights, table, V, K, F, 0};
    return run_blocks(&job, 8, running_sum, 9, dqbs_vertex, out, out_n, v0, v1);
}

int cor(const float *R rest, const float *R centres, const float *R rnorm, const int32_t *R joints,
        const float *R weights, i64 V, i64 K, const float *R table, i64 F, float *R out, float *R out_n,
        int running_sum, i64 v0, i64 v1) {
    const Job job = {rest, rnorm, centres, joints, weights, table, V, K, F, running_sum};
    return run_blocks(&job, 0, 0, 8, cor_vertex, out, out_n, v0, v1);
}

/* out[f] = (min, max) over the vertices of points[f]; points (F, V, 3), out (F, 2, 3); frames
 * [f0, f1). */
int frame_bounds(const float *R points, i64 V, float *R out, i64 f0, i64 f1) {
    for (i64 f = f0; f < f1; f++) {
        const float *p = points + f * V * 3;
        float lo0 = p[0], lo1 = p[1], lo2 = p[2], hi0 = lo0, hi1 = lo1, hi2 = lo2;
        for (i64 v = 1; v < V; v++) {
            float x = p[3 * v], y = p[3 * v + 1], z = p[3 * v + 2];
            lo0 = x < lo0 ? x : lo0; hi0 = x > hi0 ? x : hi0;
            lo1 = y < lo1 ? y : lo1; hi1 = y > hi1 ? y : hi1;
            lo2 = z < lo2 ? z : lo2; hi2 = z > hi2 ? z : hi2;
        }
        float *o = out + f * 6;
        o[0] = lo0; o[1] = lo1; o[2] = lo2; o[3] = hi0; o[4] = hi1; o[5] = hi2;
    }
    return 0;
}

/* --------------------------------------------------------------------------- fixed-point text */

/* prefix + the row's values in fixed point ("%.<decimals>f") + newline per row; rows [r0, r1)
 * written from out[0]; returns the bytes written. Values finite and below 1e12 (the caller
 * checks); out large enough (the caller sizes it). */
i64 format_rows(const double *R values, i64 k, const uint8_t *R prefix, i64 plen, int decimals, uint8_t *R out,
                i64 r0, i64 r1) {
    double scale = 1.0;
    for (int d = 0; d < decimals; d++) scale *= 10.0;
    i64 pos = 0;
    uint8_t digits[32];
    for (i64 i = r0; i < r1; i++) {
        for (i64 c = 0; c < plen; c++) out[pos++] = prefix[c];
        for (i64 j = 0; j < k; j++) {
            if (j) out[pos++] = ' ';
            double x = values[i * k + j];
            int64_t q = (int64_t)nearbyint(fabs(x) * scale);
            if (signbit(x)) out[pos++] = '-';      /* like printf, also -0.0 and what rounds to 0 */
            int n = 0;
            while (q > 0 || n <= decimals) {
                digits[n++] = (uint8_t)('0' + q % 10);
                q /= 10;
            }
            for (int d = n - 1; d >= 0; d--) {
                out[pos++] = digits[d];
                if (d == decimals && decimals > 0) out[pos++] = '.';
            }
        }
        out[pos++] = '\n';
    }
    return pos;
}

/* -------------------------------------------------------------------------------- AMC scanner */

static inline int space(uint8_t c) { return c == 32 || c == 9 || c == 13 || c == 11 || c == 12; }

/* Scan AMC body bytes (see skinning/_amcscan.py for the syntax): frame numbers and their lines,
 * per bone line its joint, frame, line and value count, and the values. Name keys (FNV-1a 64)
 * sorted, with their joints. Arrays sized by the caller: lines + 1 records, n / 2 + 1 values.
 * counts[0..2] = frames, records, values. Returns 1, or 0 where the slow path must parse. */
int amc_scan(const uint8_t *R buf, i64 n, const i64 *R keys, const i64 *R joints, i64 B, const double *R pow10,
             i64 *R frame_numbers, i64 *R frame_lines, i64 *R rec_joint, i64 *R rec_frame, i64 *R rec_line,
             i64 *R rec_count, double *R values, i64 *R counts) {
    i64 nf = 0, nr = 0, nv = 0, line = 0, pos = 0;
    int ok = 1;
    while (pos < n) {
        while (pos < n && space(buf[pos])) pos++;
        if (pos >= n) break;
        uint8_t c = buf[pos];
        if (c == 10) { pos++; line++; continue; }
        if (c == 35) { while (pos < n && buf[pos] != 10) pos++; continue; }
        i64 start = pos;
        while (pos < n && !space(buf[pos]) && buf[pos] != 10 && buf[pos] != 35) pos++;
        int digits = 1;
        for (i64 k = start; k < pos; k++)
            if (buf[k] < 48 || buf[k] > 57) { digits = 0; break; }
        if (digits) {
            i64 q = pos;
            while (q < n && space(buf[q])) q++;
            if ((q < n && buf[q] != 10) || pos - start > 18) { ok = 0; break; }
            i64 value = 0;
            for (i64 k = start; k < pos; k++) value = value * 10 + (buf[k] - 48);
            frame_numbers[nf] = value;
            frame_lines[nf] = line;
            nf++;
            pos = q;
            continue;
        }
        uint64_t h = 14695981039346656037ull;
        for (i64 k = start; k < pos; k++) h = (h ^ (uint64_t)buf[k]) * 1099511628211ull;
        i64 key = (i64)h, lo = 0, hi = B;
        while (lo < hi) {
            i64 mid = (lo + hi) / 2;
            if (keys[mid] < key) lo = mid + 1; else hi = mid;
        }
        if (lo >= B || keys[lo] != key || nf == 0) { ok = 0; break; }
        rec_joint[nr] = joints[lo];
        rec_frame[nr] = nf - 1;
        rec_line[nr] = line;
        i64 count = 0;
        for (;;) {
            while (pos < n && space(buf[pos])) pos++;
            if (pos >= n || buf[pos] == 10 || buf[pos] == 35) break;
            int negative = 0;
            if (buf[pos] == 45 || buf[pos] == 43) { negative = buf[pos] == 45; pos++; }
            i64 mantissa = 0, scale = 0;
            int n_digits = 0, seen = 0;
            while (pos < n && buf[pos] >= 48 && buf[pos] <= 57) {
                if (n_digits < 15) {
                    mantissa = mantissa * 10 + (buf[pos] - 48);
                    if (mantissa) n_digits++;
                } else ok = 0;
                seen = 1;
                pos++;
            }
            if (pos < n && buf[pos] == 46) {
                pos++;
                while (pos < n && buf[pos] >= 48 && buf[pos] <= 57) {
                    if (n_digits < 15) {
                        mantissa = mantissa * 10 + (buf[pos] - 48);
                        if (mantissa) n_digits++;
                        scale--;
                    } else ok = 0;
                    seen = 1;
                    pos++;
                }
            }
            if (!seen) ok = 0;
            if (pos < n && (buf[pos] == 101 || buf[pos] == 69)) {
                pos++;
                i64 esign = 1, e = 0, e_digits = 0;
                if (pos < n && (buf[pos] == 45 || buf[pos] == 43)) { esign = buf[pos] == 45 ? -1 : 1; pos++; }
                while (pos < n && buf[pos] >= 48 && buf[pos] <= 57) {
                    if (e < 10000) e = e * 10 + (buf[pos] - 48);
                    e_digits++;
                    pos++;
                }
                if (!e_digits) ok = 0;
                scale += esign * e;
            }
            if (pos < n && !space(buf[pos]) && buf[pos] != 10 && buf[pos] != 35) ok = 0;
            if (!ok) break;
            double x;
            if (mantissa == 0) x = 0.0;
            else if (scale >= 0) {
                if (scale > 22) { ok = 0; break; }
                x = (double)mantissa * pow10[scale];
            } else {
                if (-scale > 22) { ok = 0; break; }
                x = (double)mantissa / pow10[-scale];
            }
            values[nv++] = negative ? -x : x;
            count++;
        }
        if (!ok) break;
        rec_count[nr] = count;
        nr++;
    }
    counts[0] = nf; counts[1] = nr; counts[2] = nv;
    return ok;
}

/* ------------------------------------------------------------------------ centres of rotation */

/* The mean weights of triangle t as (joint, weight) lists; returns their count. */
static i64 triangle_influences(const i64 *R triangles, const i64 *R joints, const double *R weights, i64 K, i64 t,
                               i64 *R tj, double *R tw) {
    i64 n = 0;
    for (int c = 0; c < 3; c++) {
        i64 v = triangles[3 * t + c];
        for (i64 k = 0; k < K; k++) {
            double w = weights[v * K + k];
            if (w <= 0.0) continue;
            i64 j = joints[v * K + k], m;
            for (m = 0; m < n; m++)
                if (tj[m] == j) { tw[m] += w / 3.0; break; }
            if (m == n) { tj[n] = j; tw[n] = w / 3.0; n++; }
        }
    }
    return n;
}

/* counts[t] = the influence pairs of triangle t; or, with keys non-NULL, per (triangle, pair)
 * from offsets[t]: key j * J + k (j < k), the triangle and (w_tj, w_tk). */
int cor_pairs(const i64 *R triangles, i64 T, const i64 *R joints, const double *R weights, i64 K, i64 n_joints,
              i64 *R counts, const i64 *R offsets, i64 *R keys, i64 *R entries, double *R pair_weights) {
    i64 *tj = malloc(sizeof(i64) * 3 * K);
    double *tw = malloc(sizeof(double) * 3 * K);
    if (!tj || !tw) { free(tj); free(tw); return -1; }
    for (i64 t = 0; t < T; t++) {
        i64 n = triangle_influences(triangles, joints, weights, K, t, tj, tw);
        if (!keys) { counts[t] = n * (n - 1) / 2; continue; }
        i64 p = offsets[t];
        for (i64 a = 0; a < n; a++)
            for (i64 b = a + 1; b < n; b++) {
                int first = tj[a] < tj[b];
                keys[p] = (first ? tj[a] : tj[b]) * n_joints + (first ? tj[b] : tj[a]);
                entries[p] = t;
                pair_weights[2 * p] = first ? tw[a] : tw[b];
                pair_weights[2 * p + 1] = first ? tw[b] : tw[a];
                p++;
            }
    }
    free(tj); free(tw);
    return 0;
}

/* exp(-x) for 0 <= x <= 256 * 0.4, straight-line (vectorises, where libm's exp does not): a
 * degree-14 Taylor polynomial of exp(-x / 256), squared 8 times; relative error ~1e-14. */
static inline double exp_fast(double x) {
    double y = x * (1.0 / 256.0);
    double e = 1.0 - y * (1.0 - y * (1.0 / 2) * (1.0 - y * (1.0 / 3) * (1.0 - y * (1.0 / 4) * (1.0 - y * (1.0 / 5) * (
        1.0 - y * (1.0 / 6) * (1.0 - y * (1.0 / 7) * (1.0 - y * (1.0 / 8) * (1.0 - y * (1.0 / 9) * (
        1.0 - y * (1.0 / 10) * (1.0 - y * (1.0 / 11) * (1.0 - y * (1.0 / 12) * (1.0 - y * (1.0 / 13) * (
        1.0 - y * (1.0 / 14))))))))))))));
    for (int i = 0; i < 8; i++) e = e * e;
    return e;
}

/* centres[v] = sum s a_t c_t / sum s a_t over the groups of v's influence pairs (NaN where the
 * sum is 0); groups (G,) sorted pair keys, starts (G + 1,), table (6, P) rows w_tj, w_tk, mass,
 * mass * centroid xyz; kappa = 1 / sigma^2; fast: every exponent in exp_fast's range.
 * Vertices [v0, v1). */
int cor_vertex_centres(const i64 *R joints, const double *R weights, i64 K, i64 n_joints, const i64 *R groups,
                       i64 G, const i64 *R starts, const double *R table, i64 P, double kappa, int fast,
                       double *R centres, i64 v0, i64 v1) {
    const double *tj = table, *tk = table + P, *mass = table + 2 * P, *mx = table + 3 * P, *my = table + 4 * P,
                 *mz = table + 5 * P;
    for (i64 v = v0; v < v1; v++) {
        double num0 = 0.0, num1 = 0.0, num2 = 0.0, den = 0.0;
        for (i64 a = 0; a < K; a++) {
            double wa = weights[v * K + a];
            if (wa <= 0.0) continue;
            for (i64 b = 0; b < K; b++) {
                double wb = weights[v * K + b];
                i64 ja = joints[v * K + a], jb = joints[v * K + b];
                if (wb <= 0.0 || ja >= jb) continue;        /* each pair once, as j < k */
                i64 key = ja * n_joints + jb, lo = 0, hi = G;
                while (lo < hi) {
                    i64 mid = (lo + hi) / 2;
                    if (groups[mid] < key) lo = mid + 1; else hi = mid;
                }
                if (lo >= G || groups[lo] != key) continue;
                double s0 = 0.0, s1 = 0.0, s2 = 0.0, s3 = 0.0;
                if (fast) {
#pragma omp simd reduction(+ : s0, s1, s2, s3)
                    for (i64 p = starts[lo]; p < starts[lo + 1]; p++) {
                        double d = wa * tk[p] - wb * tj[p];
                        double e = exp_fast(d * d * kappa);
                        s0 += mass[p] * e; s1 += mx[p] * e; s2 += my[p] * e; s3 += mz[p] * e;
                    }
                } else {
                    for (i64 p = starts[lo]; p < starts[lo + 1]; p++) {
                        double d = wa * tk[p] - wb * tj[p];
                        double e = exp(-d * d * kappa);
                        s0 += mass[p] * e; s1 += mx[p] * e; s2 += my[p] * e; s3 += mz[p] * e;
                    }
                }
                double ab = wa * wb;
                den += ab * s0; num0 += ab * s1; num1 += ab * s2; num2 += ab * s3;
            }
        }
        if (den > 0.0) {
            centres[3 * v] = num0 / den; centres[3 * v + 1] = num1 / den; centres[3 * v + 2] = num2 / den;
        } else {
            centres[3 * v] = NAN; centres[3 * v + 1] = NAN; centres[3 * v + 2] = NAN;
        }
    }
    return 0;
}
