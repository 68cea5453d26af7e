// snakejax kernel driver: candidates -> lane groups -> threads, and the XLA FFI handler.
//
// Hand-written, physics-free.  Expects, from the generated part:
//   static void kernel_group(const void* const* in, void* const* out, int64_t n_steps);
//   constexpr int N_IN, N_OUT;  static const Port IN_PORTS[N_IN], OUT_PORTS[N_OUT];
// Inputs are candidate-major ((C, size) for a lane port, (size,) for a shared one); every
// group of W candidates is gathered into lane vectors, run, and scattered back.  A short
// last group repeats its last candidate in the spare lanes (their results are dropped).
// Groups never interact, so a candidate's result depends neither on its group, nor on the
// batch size, nor on the thread count.
#include <algorithm>
#include <atomic>
#include <string>
#include <thread>
#include <vector>

namespace snakejax {

// Runs groups taken from `next` until none is left (groups cost different amounts: a group
// off the ground skips contact work, so threads take groups dynamically).
static void run_groups(int64_t C, const void* const* in, void* const* out, int64_t n_steps, std::atomic<int64_t>* next,
                       int64_t groups) {
  std::vector<std::vector<unsigned char>> ibuf(N_IN), obuf(N_OUT);
  const void* ip[N_IN > 0 ? N_IN : 1];
  void* op[N_OUT > 0 ? N_OUT : 1];
  for (int k = 0; k < N_IN; ++k) {
    ibuf[k].resize(IN_PORTS[k].size * W * IN_PORTS[k].vec_bytes + 64);
    ip[k] = (const void*)(((uintptr_t)ibuf[k].data() + 63) & ~(uintptr_t)63);
  }
  for (int k = 0; k < N_OUT; ++k) {
    obuf[k].resize(OUT_PORTS[k].size * (OUT_PORTS[k].rows ? n_steps : 1) * W * OUT_PORTS[k].vec_bytes + 64);
    op[k] = (void*)(((uintptr_t)obuf[k].data() + 63) & ~(uintptr_t)63);
  }
  for (int64_t g; (g = next->fetch_add(1)) < groups;) {
    for (int k = 0; k < N_IN; ++k) {
      const Port& p = IN_PORTS[k];
      const unsigned char* src = (const unsigned char*)in[k];
      unsigned char* dst = (unsigned char*)ip[k];
      for (int64_t e = 0; e < p.size; ++e) {
        for (int l = 0; l < W; ++l) {
          int64_t c = std::min<int64_t>(g * W + l, C - 1);
          const unsigned char* s = src + ((p.lane ? c * p.size : 0) + e) * p.mem_bytes;
          unsigned char* d = dst + (e * W + l) * p.vec_bytes;
          if (p.is_bool) {
            std::memset(d, *s ? 0xff : 0, p.vec_bytes);
          } else {
            std::memcpy(d, s, p.mem_bytes);
          }
        }
      }
    }
    kernel_group(ip, op, n_steps);
    for (int k = 0; k < N_OUT; ++k) {
      const Port& p = OUT_PORTS[k];
      const unsigned char* src = (const unsigned char*)op[k];
      unsigned char* dst = (unsigned char*)out[k];
      const int64_t size = p.size * (p.rows ? n_steps : 1);
      for (int64_t e = 0; e < size; ++e) {
        for (int l = 0; l < W && g * W + l < C; ++l) {
          int64_t c = g * W + l;
          const unsigned char* s = src + (e * W + l) * p.vec_bytes;
          unsigned char* d = dst + (c * size + e) * p.mem_bytes;
          if (p.is_bool) {
            *d = (*s != 0);
          } else {
            std::memcpy(d, s, p.mem_bytes);
          }
        }
      }
    }
  }
}

static void run(int64_t C, const void* const* in, void* const* out, int64_t n_steps, int64_t threads) {
  int64_t groups = (C + W - 1) / W;
  threads = std::max<int64_t>(1, std::min<int64_t>(threads, groups));
  std::atomic<int64_t> next{0};
  if (threads == 1) {
    run_groups(C, in, out, n_steps, &next, groups);
    return;
  }
  std::vector<std::thread> pool;
  for (int64_t t = 1; t < threads; ++t) pool.emplace_back(run_groups, C, in, out, n_steps, &next, groups);
  run_groups(C, in, out, n_steps, &next, groups);
  for (auto& th : pool) th.join();
}

}  // namespace snakejax

// Plain C entry (ctypes, benchmarks): in/out as described above.
extern "C" int snakejax_run(int64_t C, const void* const* in, void* const* out, int64_t n_steps, int64_t threads) {
  if (C < 1) return 1;
  snakejax::run(C, in, out, n_steps, threads);
  return 0;
}

extern "C" int snakejax_lanes() { return W; }

#ifdef SNAKEJAX_WITH_FFI
#include "xla/ffi/api/ffi.h"
namespace ffi = xla::ffi;

static ffi::Error snakejax_ffi_impl(ffi::RemainingArgs args, ffi::RemainingRets rets, int64_t n_steps,
                                    int64_t threads) {
  if ((int)args.size() != N_IN || (int)rets.size() != N_OUT) {
    return ffi::Error(ffi::ErrorCode::kInvalidArgument,
                      "snakejax kernel: expected " + std::to_string(N_IN) + " inputs and " + std::to_string(N_OUT) +
                          " outputs, got " + std::to_string(args.size()) + " and " + std::to_string(rets.size()));
  }
  const void* in[N_IN > 0 ? N_IN : 1];
  void* out[N_OUT > 0 ? N_OUT : 1];
  int64_t C = -1;
  for (int k = 0; k < N_IN; ++k) {
    auto b = args.get<ffi::AnyBuffer>(k);
    if (!b.has_value()) return b.error();
    in[k] = b.value().untyped_data();
    int64_t n = (int64_t)b.value().element_count();
    if (IN_PORTS[k].lane) {
      int64_t c = IN_PORTS[k].size ? n / IN_PORTS[k].size : 0;
      if (C < 0) C = c;
      if (c != C || c * IN_PORTS[k].size != n)
        return ffi::Error(ffi::ErrorCode::kInvalidArgument, "snakejax kernel: inconsistent batch in input " + std::to_string(k));
    } else if (n != IN_PORTS[k].size) {
      return ffi::Error(ffi::ErrorCode::kInvalidArgument, "snakejax kernel: wrong size of shared input " + std::to_string(k));
    }
  }
  for (int k = 0; k < N_OUT; ++k) {
    auto r = rets.get<ffi::AnyBuffer>(k);
    if (!r.has_value()) return r.error();
    out[k] = r.value()->untyped_data();
  }
  if (C < 1) return ffi::Error(ffi::ErrorCode::kInvalidArgument, "snakejax kernel: no candidates");
  snakejax::run(C, in, out, n_steps, threads);
  return ffi::Error::Success();
}

XLA_FFI_DEFINE_HANDLER_SYMBOL(snakejax_ffi, snakejax_ffi_impl,
                              ffi::Ffi::Bind().RemainingArgs().RemainingRets().Attr<int64_t>("n_steps").Attr<int64_t>(
                                  "threads"));
#endif
