// One core's peak compute and memory bandwidth: the ceilings of the roofline in
// benches/ENCODER.md ("The physical limit", benches/roofline.py). x86-64 only.
// Prints one JSON object. 1 MAC = 2 ops. Each figure is the best of REPS trials (the
// one least disturbed by other work). Built and run by benches/encoder.sh:
//   gcc -O2 -march=native benches/peak.c -o peak && taskset -c 0 ./peak
#include <immintrin.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#define REPS 5
#define ITERS 50000000L
#define X6(X) X(0) X(1) X(2) X(3) X(4) X(5)
#define X8(X) X6(X) X(6) X(7)
#define X12(X) X8(X) X(8) X(9) X(10) X(11)
// Tells the compiler `v` may have changed, so products of loop-invariant operands are
// computed every iteration instead of once before the loop.
#define OPAQUE(v) __asm__ volatile("" : "+x"(v))
// Every kernel adds its accumulators here and main prints it: no loop is dead code.
static double sink;
#define SINK(i) sink += a##i[0];

static double now(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return t.tv_sec + t.tv_nsec * 1e-9;
}

// a = a * x + y on 12 independent accumulators: more than an FMA's latency × ports
// (4 × 2 on Zen 3 and Skylake), so the loop is throughput-bound, not latency-bound.
__attribute__((target("avx2,fma"))) static double fma256(float seed) {
    __m256 x = _mm256_set1_ps(0.999999f), y = _mm256_set1_ps(seed);
#define D(i) __m256 a##i = _mm256_set1_ps(seed * i);
    X12(D)
    double t = now();
    for (long n = 0; n < ITERS; n++) {
#define F(i) a##i = _mm256_fmadd_ps(a##i, x, y);
        X12(F)
    }
    t = now() - t;
    X12(SINK)
    return 12.0 * 8 * 2 * ITERS / t / 1e9;
}
#undef D
#undef F

// The same with 512-bit FMAs, where the CPU has them (tract then uses AVX-512 kernels).
__attribute__((target("avx512f"))) static double fma512(float seed) {
    __m512 x = _mm512_set1_ps(0.999999f), y = _mm512_set1_ps(seed);
#define D(i) __m512 a##i = _mm512_set1_ps(seed * i);
    X12(D)
    double t = now();
    for (long n = 0; n < ITERS; n++) {
#define F(i) a##i = _mm512_fmadd_ps(a##i, x, y);
        X12(F)
    }
    t = now() - t;
    X12(SINK)
    return 12.0 * 16 * 2 * ITERS / t / 1e9;
}
#undef D
#undef F

// u8 × s8 pairs -> i16 (vpmaddubsw), pairs of i16 -> i32 (vpmaddwd by 1), accumulate
// (vpaddd): 32 MACs a step, tract's AVX2 int8 kernel sequence. Six distinct operand
// pairs (2 u × 3 s, like a kernel's activations × weights) so that no step is a copy of
// another; the chain through each accumulator is one vpaddd, so six hide its latency,
// and all fit the 16 ymm registers.
__attribute__((target("avx2"))) static double dot256(int seed) {
    __m256i u0 = _mm256_set1_epi8((char)(seed | 1)), u1 = _mm256_set1_epi8(5), one = _mm256_set1_epi16(1);
    __m256i s0 = _mm256_set1_epi8(3), s1 = _mm256_set1_epi8(-7), s2 = _mm256_set1_epi8(11);
#define D(i) __m256i a##i = _mm256_set1_epi32(i);
    X6(D)
    double t = now();
    for (long n = 0; n < ITERS; n++) {
        OPAQUE(u0);
        OPAQUE(u1);
#define F(i, u, s) a##i = _mm256_add_epi32(a##i, _mm256_madd_epi16(_mm256_maddubs_epi16(u, s), one));
        F(0, u0, s0) F(1, u1, s0) F(2, u0, s1) F(3, u1, s1) F(4, u0, s2) F(5, u1, s2)
    }
    t = now() - t;
    X6(SINK)
    return 6.0 * 32 * 2 * ITERS / t / 1e9;
}
#undef D
#undef F

// AVX-512 VNNI: vpdpbusd does the three steps in one instruction, 64 MACs.
__attribute__((target("avx512f,avx512vnni"))) static double dot512(int seed) {
    __m512i u = _mm512_set1_epi8((char)(seed | 1)), s = _mm512_set1_epi8(3);
#define D(i) __m512i a##i = _mm512_set1_epi32(i);
    X12(D)
    double t = now();
    for (long n = 0; n < ITERS; n++) {
#define F(i) a##i = _mm512_dpbusd_epi32(a##i, u, s);
        X12(F)
    }
    t = now() - t;
    X12(SINK)
    return 12.0 * 64 * 2 * ITERS / t / 1e9;
}
#undef D
#undef F

// Streaming read of a buffer far larger than the L3, 256 bytes an iteration into
// 8 independent 256-bit sums.
__attribute__((target("avx2"))) static double read_bw(const __m256i *buf, size_t bytes) {
#define D(i) __m256i a##i = _mm256_setzero_si256();
    X8(D)
    double t = now();
    for (size_t n = 0; n < bytes / 32; n += 8) {
#define F(i) a##i = _mm256_add_epi64(a##i, _mm256_load_si256(buf + n + i));
        X8(F)
    }
    t = now() - t;
    X8(SINK)
    return bytes / t / 1e9;
}

int main(int argc, char **argv) {
    (void)argv; // argc seeds the operands, which the compiler therefore cannot fold
    if (!__builtin_cpu_supports("avx2") || !__builtin_cpu_supports("fma"))
        return fprintf(stderr, "peak: needs AVX2 and FMA\n"), 1;
    int avx512 = __builtin_cpu_supports("avx512f"), vnni = avx512 && __builtin_cpu_supports("avx512vnni");
    size_t bytes = (size_t)1 << 30;
    __m256i *buf = aligned_alloc(64, bytes);
    if (!buf)
        return fprintf(stderr, "peak: no 1 GiB buffer\n"), 1;
    memset(buf, argc, bytes); // fault every page in before timing
    double f32 = 0, f32_512 = 0, i8 = 0, bw = 0, v;
    for (int r = 0; r < REPS; r++) {
        if ((v = fma256(argc * 1e-3f)) > f32) f32 = v;
        if (avx512 && (v = fma512(argc * 1e-3f)) > f32_512) f32_512 = v;
        if ((v = vnni ? dot512(argc) : dot256(argc)) > i8) i8 = v;
        if ((v = read_bw(buf, bytes)) > bw) bw = v;
    }
    printf("{\"f32_gflops\": %.1f, \"f32_isa\": \"%s\", \"int8_gops\": %.1f, \"int8_isa\": \"%s\", "
           "\"read_gbs\": %.2f, \"read_buffer_mib\": %zu, \"reps\": %d, \"sink\": %g}\n",
           f32_512 > f32 ? f32_512 : f32, f32_512 > f32 ? "avx512f vfmadd zmm" : "avx2 vfmadd ymm",
           i8, vnni ? "avx512vnni vpdpbusd zmm" : "avx2 vpmaddubsw+vpmaddwd+vpaddd ymm",
           bw, bytes >> 20, REPS, sink);
    free(buf);
    return 0;
}
