// snakejax kernel runtime: SIMD lane types and the helpers the generated code calls.
//
// Hand-written, physics-free.  The build prepends
//   #define SNAKEJAX_LANES <W>        (candidates per vector)
//   #define SNAKEJAX_MASK_BITS <32|64> (width of a bool mask: the kernel's float width)
// and appends the generated group function, its port tables and driver.h.
#include <cmath>
#include <cstdint>
#include <cstring>
#include <vector>
#if defined(__x86_64__)
#include <immintrin.h>
#endif

#ifndef SNAKEJAX_LANES
#error "SNAKEJAX_LANES must be defined"
#endif

constexpr int W = SNAKEJAX_LANES;

typedef float vf32 __attribute__((vector_size(4 * W)));
typedef double vf64 __attribute__((vector_size(8 * W)));
typedef int32_t vi32 __attribute__((vector_size(4 * W)));
typedef uint32_t vu32 __attribute__((vector_size(4 * W)));
typedef int64_t vi64 __attribute__((vector_size(8 * W)));
typedef uint64_t vu64 __attribute__((vector_size(8 * W)));
#if SNAKEJAX_MASK_BITS == 32
typedef vi32 vmask;
#else
typedef vi64 vmask;
#endif

// One input or output of the kernel: elements per candidate, bytes in memory and in a lane
// vector element, per-candidate (lane) or shared, bool (1 byte in memory, a mask in lanes).
struct Port {
  int64_t size;
  int mem_bytes;
  int vec_bytes;
  int lane;
  int is_bool;
  int rows;  // outputs only: one row of `size` elements per iteration of the runtime loop
};

template <class V, class S>
static inline V splat(S s) {
  V v;
  for (int i = 0; i < W; ++i) v[i] = s;
  return v;
}

// Whether any bit of a vector is set: one (v)ptest where the vector is a native register,
// else the OR of its 64-bit words.
template <class V>
static inline bool any_bit(V m) {
  static_assert(sizeof(V) % 8 == 0, "vector of whole 64-bit words");
#if defined(__x86_64__) && defined(__AVX512F__)
  if constexpr (sizeof(V) == 64) {
    __m512i x;
    std::memcpy(&x, &m, 64);
    return _mm512_test_epi64_mask(x, x) != 0;
  }
#endif
#if defined(__x86_64__) && defined(__AVX__)
  if constexpr (sizeof(V) == 32) {
    __m256i x;
    std::memcpy(&x, &m, 32);
    return !_mm256_testz_si256(x, x);
  }
#endif
#if defined(__x86_64__) && defined(__SSE4_1__)
  if constexpr (sizeof(V) == 16) {
    __m128i x;
    std::memcpy(&x, &m, 16);
    return !_mm_testz_si128(x, x);
  }
#endif
  uint64_t w[sizeof(V) / 8];
  std::memcpy(w, &m, sizeof m);
  uint64_t acc = 0;
  for (size_t i = 0; i < sizeof(V) / 8; ++i) acc |= w[i];
  return acc != 0;
}

// Square roots as one instruction where the vector is a native register (IEEE, correctly
// rounded, as XLA's); else per lane.
template <class V, class S>
static inline V sqrt_lanes(V a, S (*one)(S)) {
  V r;
  for (int i = 0; i < W; ++i) r[i] = one(a[i]);
  return r;
}
static inline float sqrt1f(float x) { return __builtin_sqrtf(x); }
static inline double sqrt1(double x) { return __builtin_sqrt(x); }
static inline vf32 vsqrt(vf32 a) {
#if defined(__x86_64__) && defined(__AVX512F__) && SNAKEJAX_LANES == 16
  return (vf32)_mm512_sqrt_ps((__m512)a);
#elif defined(__x86_64__) && defined(__AVX__) && SNAKEJAX_LANES == 8
  return (vf32)_mm256_sqrt_ps((__m256)a);
#elif defined(__x86_64__) && SNAKEJAX_LANES == 4
  return (vf32)_mm_sqrt_ps((__m128)a);
#else
  return sqrt_lanes(a, sqrt1f);
#endif
}
static inline vf64 vsqrt(vf64 a) {
#if defined(__x86_64__) && defined(__AVX512F__) && SNAKEJAX_LANES == 8
  return (vf64)_mm512_sqrt_pd((__m512d)a);
#elif defined(__x86_64__) && defined(__AVX__) && SNAKEJAX_LANES == 4
  return (vf64)_mm256_sqrt_pd((__m256d)a);
#elif defined(__x86_64__) && SNAKEJAX_LANES == 2
  return (vf64)_mm_sqrt_pd((__m128d)a);
#else
  return sqrt_lanes(a, sqrt1);
#endif
}

// Whether any lane of a mask is set (a branch some candidate of the group takes).
static inline bool any_lane(vmask m) { return any_bit(m); }

// XLA semantics: max/min propagate NaN (a NaN in either operand gives NaN).
template <class V>
static inline V vmax(V a, V b) { return (a > b) | (a != a) ? a : b; }
template <class V>
static inline V vmin(V a, V b) { return (a < b) | (a != a) ? a : b; }

static inline vf32 vabs(vf32 a) { return (vf32)((vi32)a & splat<vi32>(0x7fffffff)); }
static inline vf64 vabs(vf64 a) { return (vf64)((vi64)a & splat<vi64>(0x7fffffffffffffffLL)); }
static inline vi32 vabs(vi32 a) { return a < 0 ? -a : a; }
static inline vi64 vabs(vi64 a) { return a < 0 ? -a : a; }

// sign(x): -1, 0 or +1 with the sign of zero kept and NaN passed through.
template <class V>
static inline V vsign(V a) {
  V one = splat<V>(1), zero = splat<V>(0);
  return a > zero ? one : (a < zero ? -one : a);
}

// fmod for float32 lanes, bit for bit as libm's fmodf, without a call per lane: in double,
// with q = trunc(|a| / |b|) < 2^29, |a| - q|b| is exact (a multiple of ulp(b) below 2^53 of
// them), the rounded quotient is off by at most one and one correction each way fixes it;
// the result takes the sign of a.  Lanes outside that range (|a/b| >= 2^29, b = 0, an
// infinite or NaN operand) go to libm.  Each half of the lanes is done as one native vector
// of doubles (a W-lane vector of doubles is two registers, and GCC scalarises its compares).
typedef float vf32h __attribute__((vector_size(2 * W)));
typedef double vf64h __attribute__((vector_size(4 * W)));
typedef int64_t vi64h __attribute__((vector_size(4 * W)));
typedef int32_t vi32h __attribute__((vector_size(2 * W)));

static inline vf32h fmod_half(vf32h a, vf32h b, bool& rest) {
  vf64h x = __builtin_convertvector(a, vf64h), y = __builtin_convertvector(b, vf64h);
  x = x < 0 ? -x : x;
  y = y < 0 ? -y : y;
  vi64h ok = (y > 0) & (y < __builtin_inf()) & (x < y * 0x1p29);
  vf64h q = __builtin_convertvector(__builtin_convertvector(ok ? x / y : vf64h{} , vi32h), vf64h);
  vf64h r = x - q * y;
  r = r < 0 ? r + y : r;
  r = r >= y ? r - y : r;
  rest = rest || any_bit(~ok);
  vf32h m = __builtin_convertvector(r, vf32h);
  return (vf32h)((vi32h)m | ((vi32h)a & (vi32h){} + (int32_t)0x80000000u));
}

static inline vf32 vfmod(vf32 a, vf32 b) {
  vf32h ah[2], bh[2], oh[2];
  std::memcpy(ah, &a, sizeof a);
  std::memcpy(bh, &b, sizeof b);
  bool rest = false;
  oh[0] = fmod_half(ah[0], bh[0], rest);
  oh[1] = fmod_half(ah[1], bh[1], rest);
  vf32 out;
  std::memcpy(&out, oh, sizeof out);
  if (__builtin_expect(rest, 0))  // the lanes outside the exact range, by libm
    for (int i = 0; i < W; ++i) {
      float ax = __builtin_fabsf(a[i]), ay = __builtin_fabsf(b[i]);
      if (!(ay > 0 && ay < __builtin_inff() && (double)ax < (double)ay * 0x1p29)) out[i] = fmodf(a[i], b[i]);
    }
  return out;
}

// The transcendental helpers (vsin, vexp, ... : libmvec where it has them, else libm per
// lane) are generated by snakejax.kernel.build.math_helpers and follow this header.
