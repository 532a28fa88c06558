#include "model/profile.h"

#include <ATen/record_function.h>  // at::addThreadLocalCallback, RecordFunctionCallback
#include <c10/core/CPUAllocator.h> // c10::GetCPUAllocator, c10::SetCPUAllocator

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cstring>
#include <memory>
#include <mutex>

#include "common/error.h"  // GDLAM_CHECK

namespace gdlam::model {

namespace {

// The callbacks are thread-local, and LibTorch carries them to the threads that run work for
// this one (the CUDA autograd thread runs a GPU backward): so the counts are shared, under a
// lock, and only the nesting of ops is per thread. One counter and one profiler at a time.
struct FlopTotals {
  std::mutex mu;
  double flops = 0;
  std::map<std::string, double> by_op;
};
std::atomic<FlopTotals*> g_flops{nullptr};

int64_t Numel(c10::IntArrayRef s) {
  int64_t n = 1;
  for (auto d : s) n *= d;
  return n;
}

// 2 * multiply-adds of one matrix product or convolution from its input shapes; 0 for other ops.
double OpFlops(const at::RecordFunction& fn) {
  const std::string name = fn.name();
  auto in = fn.inputs();
  auto tensor = [&](size_t i) -> c10::IntArrayRef {
    return i < in.size() && in[i].isTensor() ? in[i].toTensor().sizes() : c10::IntArrayRef();
  };
  double f = 0;
  if (name == "aten::mm") {
    auto a = tensor(0), b = tensor(1);
    if (a.size() == 2 && b.size() == 2) f = 2.0 * double(a[0]) * double(a[1]) * double(b[1]);
  } else if (name == "aten::addmm") {
    auto a = tensor(1), b = tensor(2);
    if (a.size() == 2 && b.size() == 2) f = 2.0 * double(a[0]) * double(a[1]) * double(b[1]);
  } else if (name == "aten::bmm" || name == "aten::baddbmm") {
    const size_t o = name == "aten::bmm" ? 0 : 1;
    auto a = tensor(o), b = tensor(o + 1);
    if (a.size() == 3 && b.size() == 3) f = 2.0 * double(a[0]) * double(a[1]) * double(a[2]) * double(b[2]);
  } else if (name.rfind("aten::_scaled_dot_product_", 0) == 0 && name.find("_math") == std::string::npos) {
    // The fused attention kernels (CPU flash; CUDA flash, memory-efficient, cuDNN): q, k, v are
    // [B, H, L, dh], the forward's first inputs and the backward's second to fourth (after the
    // output gradient). Counted as the two products the matmul path does forward (QK^T, AV) and
    // the four it does backward, so both paths report the same useful FLOPs. The wrapper
    // aten::scaled_dot_product_attention and the math fallback are not counted: their bmm ops are.
    const bool backward = name.size() > 9 && name.compare(name.size() - 9, 9, "_backward") == 0;
    const size_t o = backward ? 1 : 0;
    auto q = tensor(o), k = tensor(o + 1);
    if (q.size() == 4 && k.size() == 4)
      f = (backward ? 8.0 : 4.0) * double(q[0]) * double(q[1]) * double(q[2]) * double(k[2]) * double(q[3]);
  } else if (name == "aten::convolution") {
    // convolution(input, weight, bias, stride, padding, dilation, transposed, output_padding, groups)
    auto x = tensor(0), w = tensor(1);
    if (x.size() == 4 && w.size() == 4 && in.size() >= 9) {
      auto stride = in[3].toIntVector(), pad = in[4].toIntVector(), dil = in[5].toIntVector();
      int64_t out = x[0] * w[0];
      for (int k = 0; k < 2; ++k) out *= (x[2 + k] + 2 * pad[k] - dil[k] * (w[2 + k] - 1) - 1) / stride[k] + 1;
      f = 2.0 * double(out) * double(Numel(w.slice(1)));
    }
  }
  return f;
}

std::unique_ptr<at::ObserverContext> OnStart(const at::RecordFunction& fn) {
  const double f = OpFlops(fn);
  FlopTotals* totals = g_flops.load();
  if (f > 0 && totals) {
    std::lock_guard<std::mutex> lock(totals->mu);
    totals->flops += f;
    totals->by_op[fn.name()] += f;
  }
  return nullptr;
}

// OpProfiler: self time per operator. Each op's context holds its start; a stack per thread
// holds the time its children took, which is taken out of its own. The rows are shared.
using ProfClock = std::chrono::steady_clock;
struct OpContext final : at::ObserverContext {
  ProfClock::time_point start;
};
struct ProfRows {
  std::mutex mu;
  std::map<std::string, OpProfiler::Row> rows;
  bool shapes = false;
};
std::atomic<ProfRows*> g_prof{nullptr};
thread_local std::vector<double> t_child;  // [depth] seconds spent in children (balanced per op)

// The row an op is counted in: its name, and with shapes its input tensors' sizes.
std::string RowKey(const at::RecordFunction& fn, bool shapes) {
  std::string key = fn.name();
  if (!shapes) return key;
  for (const auto& in : fn.inputs())
    if (in.isTensor()) {
      key += " [";
      for (auto d : in.toTensor().sizes()) key += std::to_string(d) + ",";
      key.back() = ']';
    }
  return key;
}

std::unique_ptr<at::ObserverContext> OnProfStart(const at::RecordFunction& fn) {
  ProfRows* prof = g_prof.load();
  if (!prof) return nullptr;
  auto ctx = std::make_unique<OpContext>();
  const double f = OpFlops(fn);
  {
    std::lock_guard<std::mutex> lock(prof->mu);
    prof->rows[RowKey(fn, prof->shapes)].flops += f;
  }
  t_child.push_back(0);
  ctx->start = ProfClock::now();
  return ctx;
}

void OnProfEnd(const at::RecordFunction& fn, at::ObserverContext* c) {
  ProfRows* prof = g_prof.load();
  if (!prof || !c || t_child.empty()) return;  // began before the profiler did
  const double took = std::chrono::duration<double>(ProfClock::now() - static_cast<OpContext*>(c)->start).count();
  const double children = t_child.back();
  t_child.pop_back();
  if (!t_child.empty()) t_child.back() += took;
  std::lock_guard<std::mutex> lock(prof->mu);
  auto& row = prof->rows[RowKey(fn, prof->shapes)];
  row.self_s += took - children;
  ++row.calls;
}

// Live-byte counting allocator. The size sits in a 64-byte header so the data pointer doubles as
// the context (what raw_allocate users of the CPU allocator require) and alignment is kept.
std::atomic<int64_t> g_current{0}, g_peak{0};
c10::Allocator* g_base = nullptr;
constexpr size_t kHeader = 64;

void CountingDelete(void* data) {
  if (!data) return;
  char* raw = static_cast<char*>(data) - kHeader;
  int64_t n;
  std::memcpy(&n, raw, sizeof(n));
  g_current -= n;
  g_base->raw_deallocate(raw);
}

struct CountingAllocator final : c10::Allocator {
  c10::DataPtr allocate(size_t n) override {
    char* raw = static_cast<char*>(g_base->raw_allocate(n + kHeader));
    const int64_t size = int64_t(n);
    std::memcpy(raw, &size, sizeof(size));
    const int64_t now = (g_current += size);
    int64_t peak = g_peak.load();
    while (now > peak && !g_peak.compare_exchange_weak(peak, now)) {
    }
    void* data = raw + kHeader;
    return {data, data, &CountingDelete, c10::Device(c10::DeviceType::CPU)};
  }
  c10::DeleterFnPtr raw_deleter() const override { return &CountingDelete; }
  void copy_data(void* dest, const void* src, std::size_t count) const override { default_copy_data(dest, src, count); }
};

// Makes `slot` hold `what` (owned from then on), if no other instance holds it.
template <class T>
void Claim(std::atomic<T*>& slot, std::unique_ptr<T> what, const char* who) {
  T* none = nullptr;
  GDLAM_CHECK(slot.compare_exchange_strong(none, what.get()), "a {} is already running (one at a time)", who);
  what.release();
}

}  // namespace

FlopCounter::FlopCounter() {
  Claim(g_flops, std::make_unique<FlopTotals>(), "FlopCounter");
  handle_ = at::addThreadLocalCallback(at::RecordFunctionCallback(&OnStart).needsInputs(true).scopes({at::RecordScope::FUNCTION}));
}

FlopCounter::~FlopCounter() {
  at::removeCallback(handle_);
  delete g_flops.exchange(nullptr);
}

double FlopCounter::flops() const {
  FlopTotals* totals = g_flops.load();
  std::lock_guard<std::mutex> lock(totals->mu);
  return totals->flops;
}
std::map<std::string, double> FlopCounter::by_op() const {
  FlopTotals* totals = g_flops.load();
  std::lock_guard<std::mutex> lock(totals->mu);
  return totals->by_op;
}

OpProfiler::OpProfiler(bool shapes) {
  auto prof = std::make_unique<ProfRows>();
  prof->shapes = shapes;
  Claim(g_prof, std::move(prof), "OpProfiler");
  handle_ = at::addThreadLocalCallback(
      at::RecordFunctionCallback(&OnProfStart, &OnProfEnd).needsInputs(true).scopes({at::RecordScope::FUNCTION}));
}

OpProfiler::~OpProfiler() {
  at::removeCallback(handle_);
  delete g_prof.exchange(nullptr);
}

std::vector<OpProfiler::Row> OpProfiler::rows() const {
  std::vector<Row> out;
  {
    ProfRows* prof = g_prof.load();
    std::lock_guard<std::mutex> lock(prof->mu);
    for (const auto& [name, r] : prof->rows) {
      out.push_back(r);
      out.back().name = name;
    }
  }
  std::sort(out.begin(), out.end(), [](const Row& a, const Row& b) { return a.self_s > b.self_s; });
  return out;
}

void MemoryCounter::Install() {
  static CountingAllocator alloc;
  if (g_base) return;
  g_base = c10::GetCPUAllocator();
  c10::SetCPUAllocator(&alloc, /*priority=*/100);
}
int64_t MemoryCounter::current() { return g_current.load(); }
int64_t MemoryCounter::peak() { return g_peak.load(); }
void MemoryCounter::ResetPeak() { g_peak = g_current.load(); }

}  // namespace gdlam::model
