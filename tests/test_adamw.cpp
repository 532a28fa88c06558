// AdamW and its weight-decay groups (issue 9): which tensors decay, a tensor with no gradient
// and no decay stays bit-identical, a decayed one shrinks by (1 - lr wd) per step, and a decayed
// step with a gradient is PyTorch's AdamW. The sharded optimizer's arithmetic is the replicated
// one's, bit for bit, and its moments survive a gather and a reload.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <condition_variable>
#include <mutex>
#include <set>
#include <thread>

#include "config/config.h"       // config::Load
#include "model/gdlam_model.h"   // GdlamModel
#include "model/weight_decay.h"  // DecayedParameters
#include "worker/adamw.h"        // AdamW
#include "worker/communicator.h"  // MakeLocalCommunicator
#include "worker/grad_buckets.h"  // GradBuckets
#include "worker/sharded_adamw.h" // ShardedAdamW

namespace gdlam::worker {
namespace {

const std::string kSrc = GDLAM_SOURCE_DIR;

GradBuckets::Options Opts(double mb, bool shard, bool on_device, torch::ScalarType type = torch::kFloat) {
  GradBuckets::Options o;
  o.bucket_mb = mb, o.shard = shard, o.on_device = on_device, o.reduce_type = type;
  return o;
}

TEST(AdamW, ATensorWithNoGradientAndNoDecayStaysBitIdentical) {
  torch::manual_seed(0);
  auto kept = torch::randn({5, 3}), decayed = kept.clone();
  kept.mutable_grad() = torch::zeros_like(kept);
  decayed.mutable_grad() = torch::zeros_like(decayed);
  const auto start = kept.clone();
  AdamW opt({{"kept", kept}, {"decayed", decayed}}, 0.9, 0.999, 1e-8, 1e-2, {false, true});
  const int steps = 5000;
  for (int i = 0; i < steps; ++i) opt.Step(1e-3);
  EXPECT_TRUE(torch::equal(kept, start));
  // Decoupled decay alone: p (1 - lr wd)^steps, with the factor as the float32 multiply sees it;
  // each of the `steps` float products rounds by at most 2^-24 relative.
  const double factor = std::pow(double(float(1 - 1e-3 * 1e-2)), steps);
  const auto expect = start.to(torch::kDouble) * factor;
  const auto bound = expect.abs() * (steps * std::ldexp(1.0, -24));
  EXPECT_TRUE(((decayed.to(torch::kDouble) - expect).abs() <= bound).all().item<bool>())
      << "largest error " << (decayed.to(torch::kDouble) - expect).abs().max().item<double>();
  EXPECT_LT(factor, 0.96);  // the decay is visible at this step count
}

TEST(AdamW, ADecayedStepIsPyTorchsAdamW) {
  torch::manual_seed(1);
  auto a = torch::randn({4, 6}), b = a.clone().requires_grad_(true);
  AdamW ours({{"w", a}}, 0.9, 0.999, 1e-8, 1e-2);
  torch::optim::AdamW ref({b}, torch::optim::AdamWOptions(1e-2).weight_decay(1e-2));
  for (int i = 0; i < 20; ++i) {
    const auto g = torch::randn({4, 6});
    a.mutable_grad() = g.clone();
    b.mutable_grad() = g.clone();
    ours.Step(1e-2);
    ref.step();
  }
  EXPECT_LT((a - b.detach()).abs().max().item<double>(), 1e-6);
}

TEST(AdamW, OnlyWeightMatricesDecayByDefault) {
  const auto cfg = config::Load(kSrc + "/configs/smoke.pbtxt");
  model::GdlamModel m(cfg);
  std::set<std::string> decayed, kept;
  for (const auto& [name, d] : model::DecayedParameters(*m, false)) (d ? decayed : kept).insert(name);
  for (const char* name : {"predictor.gate.w1", "predictor.gate.w3", "predictor.blocks.0.ada_ln.weight",
                           "predictor.blocks.0.cross.wv", "predictor.blocks.0.group_mod_w", "grouped_encoder.head_weight",
                           "delta_encoder.compress_conv.weight", "pixel_decoder.to_pixels.weight"})
    EXPECT_TRUE(decayed.count(name)) << name;
  // The gate's final bias starts at -4 (every gate closed): it must not drift toward 0 by decay.
  for (const char* name : {"predictor.gate.b3", "predictor.gate.b1", "predictor.blocks.0.cross.bv",
                           "predictor.blocks.0.group_mod_b", "grouped_encoder.head_bias", "grouped_encoder.queries",
                           "grouped_encoder.prefix", "grouped_encoder.temporal", "predictor.out_norm.weight",
                           "predictor.out_norm.bias", "delta_encoder.layers.0.ls1.lambda1",
                           "pixel_decoder.to_pixels.bias", "delta_encoder.compress_conv.bias"})
    EXPECT_TRUE(kept.count(name)) << name;
  for (const auto& name : decayed) EXPECT_EQ(name.find("tokenizer."), std::string::npos) << "frozen but listed: " << name;
  for (const auto& [name, d] : model::DecayedParameters(*m, true)) EXPECT_TRUE(d) << name;  // train.decay_all
}

TEST(ShardedAdamW, OneWorkerIsTheReplicatedOptimizerBitForBit) {
  // On one worker the shard is everything, cut by the 4 MB pieces: the update, the clipping
  // scale and the all-gather must reproduce AdamW exactly (the tensor of 2^20 + 3 floats spans
  // two pieces, so a segment boundary falls inside it).
  torch::manual_seed(3);
  auto comm = MakeLocalCommunicator();
  const std::vector<std::vector<int64_t>> shapes = {{5, 3}, {int64_t(GradBuckets::kPiece) + 3}, {7}};
  std::vector<torch::Tensor> a, b;
  std::vector<std::pair<std::string, torch::Tensor>> na, nb;
  for (size_t i = 0; i < shapes.size(); ++i) {
    a.push_back(torch::randn(shapes[i]).requires_grad_(true));
    b.push_back(a.back().detach().clone());
    na.emplace_back("t" + std::to_string(i), a.back());
    nb.emplace_back("t" + std::to_string(i), b.back());
  }
  const std::vector<bool> decay = {true, true, false};
  GradBuckets buckets(a, Opts(0.5, true, false), comm.get());
  ShardedAdamW sharded(na, 0.9, 0.999, 1e-8, 1e-2, decay, &buckets, comm.get());
  AdamW ref(nb, 0.9, 0.999, 1e-8, 1e-2, decay);
  for (int step = 0; step < 4; ++step) {
    std::vector<torch::Tensor> coef;
    for (auto& p : a) {
      coef.push_back(torch::randn(p.sizes()));
      if (p.grad().defined()) p.mutable_grad().zero_();
    }
    buckets.BeginBackward(true);
    torch::Tensor loss = torch::zeros({});
    for (size_t i = 0; i < a.size(); ++i) loss = loss + (a[i] * a[i] * coef[i]).sum();
    loss.backward();
    buckets.FinishBackward();
    double sq = 0;
    for (size_t i = 0; i < b.size(); ++i) {
      b[i].mutable_grad() = (2 * b[i] * coef[i]).clone();
      sq += b[i].grad().pow(2).sum(torch::kDouble).item<double>();
    }
    // Float sums per segment (cascaded, <= 2^20 terms: ~20 roundings of 2^-24) against double.
    EXPECT_NEAR(sharded.GradSquaredNorm(), sq, 2e-6 * sq);
    sharded.ScaleGrad(0.5);
    for (auto& p : b) p.mutable_grad().mul_(0.5);
    sharded.Step(1e-2);
    ref.Step(1e-2);
    for (size_t i = 0; i < a.size(); ++i) ASSERT_TRUE(torch::equal(a[i].detach(), b[i])) << "tensor " << i << ", step " << step;
  }
  std::vector<torch::Tensor> m, v;
  sharded.GatherMoments(&m, &v);
  ASSERT_EQ(m.size(), 3u);
  for (size_t i = 0; i < m.size(); ++i) {
    EXPECT_TRUE(torch::equal(m[i], ref.exp_avg()[i])) << i;
    EXPECT_TRUE(torch::equal(v[i], ref.exp_avg_sq()[i])) << i;
  }
  // Reloaded into a fresh optimizer, the same moments come back out.
  ShardedAdamW again(na, 0.9, 0.999, 1e-8, 1e-2, decay, &buckets, comm.get());
  again.LoadMoments(m, v);
  std::vector<torch::Tensor> m2, v2;
  again.GatherMoments(&m2, &v2);
  for (size_t i = 0; i < m.size(); ++i) EXPECT_TRUE(torch::equal(m2[i], m[i]) && torch::equal(v2[i], v[i])) << i;
  EXPECT_EQ(again.state_bytes(), 2 * sizeof(float) * size_t(15 + GradBuckets::kPiece + 3 + 7));
}

// The device-memory path of the gradient buckets (NCCL on a GPU) with a stand-in reducer on the
// CPU: it records each collective it is asked for. The buckets are enqueued once each, in bucket
// order (the reverse of the parameters'), however backward orders the gradients, with one join
// after the last; with one worker (the sum of one is the identity) the .grads are those of the
// host path, bit for bit, over two micro-batches.
class RecordingReducer final : public DeviceReducer {
 public:
  void AllreduceSum(void* data, size_t n, torch::ScalarType type) override {
    calls.emplace_back(static_cast<float*>(data), n);
    types.push_back(type);
  }
  void ReduceScatterSum(float*, size_t) override { ADD_FAILURE() << "reduce-scatter without sharding"; }
  void Allgather(float*, size_t) override { ADD_FAILURE() << "all-gather without sharding"; }
  void JoinCurrentStream() override { joins.push_back(calls.size()); }
  double LastSeconds() override { return 0; }
  std::vector<std::pair<float*, size_t>> calls;
  std::vector<torch::ScalarType> types;
  std::vector<size_t> joins;
};

TEST(GradBuckets, TheDeviceReducerGetsEveryBucketOnceInOrderAndTheHostPathsGradients) {
  torch::manual_seed(4);
  auto comm = MakeLocalCommunicator();
  const std::vector<std::vector<int64_t>> shapes = {{300}, {200}, {100}, {250}, {50}};  // floats
  std::vector<torch::Tensor> host, dev;
  for (const auto& s : shapes) {
    host.push_back(torch::randn(s).requires_grad_(true));
    dev.push_back(host.back().detach().clone().requires_grad_(true));
  }
  const double mb = 400.0 * 4 / (1024 * 1024);  // buckets of up to 400 floats
  GradBuckets on_host(host, Opts(mb, false, false), comm.get());
  RecordingReducer reducer;
  GradBuckets on_device(dev, Opts(mb, false, true), comm.get());
  on_device.UseDeviceReducer(&reducer);
  ASSERT_EQ(on_device.num_buckets(), on_host.num_buckets());
  ASSERT_GE(on_device.num_buckets(), 3);
  const auto coef = [&](size_t i, int k) { return torch::full(shapes[i], double(k + 1) * 0.5 + double(i)); };
  for (auto* ps : {&host, &dev}) {
    auto& b = ps == &host ? on_host : on_device;
    for (int k = 0; k < 2; ++k) {  // two micro-batches: communicate on the last
      b.BeginBackward(k == 1);
      // Parameter 2 reaches backward first and parameter 4 not at all (its gradient is zero).
      torch::Tensor loss = ((*ps)[2] * (*ps)[2] * coef(2, k)).sum() * 3;
      for (size_t i : {0, 1, 3}) loss = loss + ((*ps)[i] * coef(i, k)).sum();
      loss.backward();
    }
    b.FinishBackward();
  }
  // One call per bucket, in the flat buffer's order (its offsets grow), and one join after all.
  ASSERT_EQ(int(reducer.calls.size()), on_device.num_buckets());
  size_t covered = 0;
  for (size_t k = 0; k < reducer.calls.size(); ++k) {
    if (k > 0) {
      EXPECT_EQ(reducer.calls[k].first, reducer.calls[k - 1].first + reducer.calls[k - 1].second) << k;
    }
    covered += reducer.calls[k].second;
  }
  EXPECT_EQ(covered, size_t(300 + 200 + 100 + 250 + 50));
  EXPECT_EQ(reducer.joins, (std::vector<size_t>{reducer.calls.size()}));
  for (size_t i = 0; i < shapes.size(); ++i) {
    EXPECT_TRUE(torch::equal(dev[i].grad(), host[i].grad())) << "parameter " << i;
  }
  EXPECT_TRUE(torch::equal(dev[4].grad(), torch::zeros({50})));
}


TEST(GradBuckets, Bfloat16BucketsRoundTheMicroBatchSumOnce) {
  // train.grad_reduce = BF16: the bucket holds bfloat16 and is reduced as such; the float32 sum
  // of the micro-batches is scaled and rounded once, and .grad is float32 again.
  torch::manual_seed(5);
  auto comm = MakeLocalCommunicator();
  std::vector<torch::Tensor> p = {torch::randn({40}).requires_grad_(true), torch::randn({3, 7}).requires_grad_(true)};
  RecordingReducer reducer;
  GradBuckets b(p, Opts(1, false, true, torch::kBFloat16), comm.get());
  b.UseDeviceReducer(&reducer);
  const auto c0 = torch::randn({40}), c1 = torch::randn({3, 7}), d0 = torch::randn({40}), d1 = torch::randn({3, 7});
  b.BeginBackward(false);
  ((p[0] * c0).sum() + (p[1] * c1).sum()).backward();
  b.BeginBackward(true);
  ((p[0] * d0).sum() + (p[1] * d1).sum()).backward();
  b.FinishBackward();
  ASSERT_EQ(reducer.types, (std::vector<torch::ScalarType>{torch::kBFloat16}));
  EXPECT_EQ(reducer.calls.at(0).second, size_t(40 + 21));
  EXPECT_EQ(p[0].grad().scalar_type(), torch::kFloat);
  EXPECT_TRUE(torch::equal(p[0].grad(), (c0 + d0).to(torch::kBFloat16).to(torch::kFloat)));
  EXPECT_TRUE(torch::equal(p[1].grad(), (c1 + d1).to(torch::kBFloat16).to(torch::kFloat)));
  EXPECT_FALSE(torch::equal(p[0].grad(), c0 + d0)) << "rounded to bfloat16";
}

// W workers as threads of one process, for the sharded device path without a GPU: a
// communicator and a reducer whose collectives meet at a barrier and read each other's buffers
// (sums in rank order, as the reference below adds them).
class Group {
 public:
  explicit Group(int w) : w_(w), ptrs_(size_t(w)), doubles_(size_t(w)) {}
  int size() const { return w_; }
  void Wait() {
    std::unique_lock<std::mutex> lock(mu_);
    const int gen = gen_;
    if (++arrived_ == w_) {
      arrived_ = 0, ++gen_;
      cv_.notify_all();
    } else {
      cv_.wait(lock, [&] { return gen_ != gen; });
    }
  }
  // Every worker's pointer, then a barrier; `f` runs on each, then a barrier.
  template <typename F>
  void Meet(int rank, void* mine, F f) {
    ptrs_[size_t(rank)] = mine;
    Wait();
    f(ptrs_);
    Wait();
  }
  double SumDouble(int rank, double v) {
    doubles_[size_t(rank)] = v;
    Wait();
    double s = 0;
    for (double x : doubles_) s += x;
    Wait();
    return s;
  }

 private:
  int w_, arrived_ = 0, gen_ = 0;
  std::mutex mu_;
  std::condition_variable cv_;
  std::vector<void*> ptrs_;
  std::vector<double> doubles_;
};

class GroupComm final : public Communicator {
 public:
  GroupComm(Group* g, int rank) : g_(g), rank_(rank) {}
  int rank() const override { return rank_; }
  int size() const override { return g_->size(); }
  int local_rank() const override { return 0; }
  int local_size() const override { return 1; }
  double AllreduceSumDouble(double v) override { return g_->SumDouble(rank_, v); }
  void Gather(const float* send, float* recv, const std::vector<int>& counts, int root) override {
    g_->Meet(rank_, const_cast<float*>(send), [&](const std::vector<void*>& all) {
      if (rank_ != root) return;
      for (size_t r = 0; r < all.size(); ++r) {
        std::copy_n(static_cast<const float*>(all[r]), counts[r], recv);
        recv += counts[r];
      }
    });
  }
  // Not used by the sharded optimizer.
  void Broadcast(float*, size_t, int) override { Unused(); }
  void BroadcastBytes(void*, size_t, int) override { Unused(); }
  void AllreduceSum(float*, size_t) override { Unused(); }
  double AllreduceMax(double) override { return Unused(), 0; }
  double AllreduceMin(double) override { return Unused(), 0; }
  int StartAllreduceSum(float*, size_t) override { return Unused(), 0; }
  bool Test(int) override { return Unused(), true; }
  void Wait(int) override { Unused(); }
  int StartAllgather(float*, const std::vector<int>&) override { return Unused(), 0; }

 private:
  static void Unused() { ADD_FAILURE() << "a collective the sharded optimizer does not use"; }
  Group* g_;
  int rank_;
};

class GroupReducer final : public DeviceReducer {
 public:
  GroupReducer(Group* g, int rank) : g_(g), rank_(size_t(rank)) {}
  void AllreduceSum(void*, size_t, torch::ScalarType) override { ADD_FAILURE() << "all-reduce while sharded"; }
  void ReduceScatterSum(float* data, size_t part) override {
    ++reduce_scatters;
    g_->Meet(int(rank_), data, [&](const std::vector<void*>& all) {
      for (size_t i = rank_ * part; i < (rank_ + 1) * part; ++i) {
        float acc = static_cast<const float*>(all[0])[i];
        for (size_t r = 1; r < all.size(); ++r) acc += static_cast<const float*>(all[r])[i];
        data[i] = acc;
      }
    });
  }
  void Allgather(float* data, size_t part) override {
    ++allgathers;
    g_->Meet(int(rank_), data, [&](const std::vector<void*>& all) {
      for (size_t r = 0; r < all.size(); ++r)
        if (r != rank_) std::copy_n(static_cast<const float*>(all[r]) + r * part, part, data + r * part);
    });
  }
  void JoinCurrentStream() override {}
  double LastSeconds() override { return 0; }
  int reduce_scatters = 0, allgathers = 0;

 private:
  Group* g_;
  size_t rank_;
};

TEST(ShardedAdamW, ThreeWorkersOnTheDeviceReducersPaddedPartsAreTheReplicatedOptimizerBitForBit) {
  // The NCCL layout: each bucket reduce-scattered in W equal padded parts, updated by its owner,
  // all-gathered. Buckets of 137, 1000 and 15 floats over W = 3, parts rounded up to 64 floats:
  // counts 64/64/9, 384/384/232 and 15/0/0 (two workers own nothing of the last). Every worker must end with the parameters
  // and moments of one AdamW on the gradients averaged in the same order, bit for bit.
  constexpr int W = 3;
  const std::vector<std::vector<int64_t>> shapes = {{5, 3}, {1000}, {7}, {130}};
  const std::vector<bool> decay = {true, true, false, true};
  const double mb = 150.0 * 4 / (1024 * 1024);  // buckets: [130 + 7], [1000], [15]
  torch::manual_seed(6);
  std::vector<torch::Tensor> init;
  for (const auto& s : shapes) init.push_back(torch::randn(s));
  std::vector<std::vector<std::vector<torch::Tensor>>> coef(3);  // [step][rank][param]
  for (auto& step : coef)
    for (int r = 0; r < W; ++r) {
      step.emplace_back();
      for (const auto& s : shapes) step.back().push_back(torch::randn(s));
    }
  const auto loss_of = [&](const std::vector<torch::Tensor>& ps, const std::vector<torch::Tensor>& c) {
    torch::Tensor loss = torch::zeros({});
    for (size_t i = 0; i < ps.size(); ++i) loss = loss + (ps[i] * ps[i] * c[i]).sum();
    return loss;
  };
  // The reference: one replicated AdamW on sum_r (g_r / W), added in rank order.
  std::vector<torch::Tensor> ref_p;
  std::vector<std::pair<std::string, torch::Tensor>> ref_named;
  for (size_t i = 0; i < init.size(); ++i) {
    ref_p.push_back(init[i].clone().requires_grad_(true));
    ref_named.emplace_back("t" + std::to_string(i), ref_p.back());
  }
  AdamW ref(ref_named, 0.9, 0.999, 1e-8, 1e-2, decay);
  for (const auto& step : coef) {
    std::vector<torch::Tensor> avg(init.size());
    for (int r = 0; r < W; ++r) {
      for (auto& p : ref_p)
        if (p.grad().defined()) p.mutable_grad().zero_();
      loss_of(ref_p, step[size_t(r)]).backward();
      for (size_t i = 0; i < init.size(); ++i) {
        auto part = ref_p[i].grad() * (1.0f / float(W));
        avg[i] = r == 0 ? part : avg[i] + part;
      }
    }
    for (size_t i = 0; i < init.size(); ++i) ref_p[i].mutable_grad() = avg[i] * 0.5;  // the clip below
    ref.Step(1e-2);
  }
  Group group(W);
  std::vector<std::vector<torch::Tensor>> got(W), got_m(W), got_v(W);
  std::vector<int> scatters(W), gathers(W), buckets_n(W);
  std::vector<std::thread> threads;
  for (int r = 0; r < W; ++r)
    threads.emplace_back([&, r] {
      GroupComm comm(&group, r);
      GroupReducer reducer(&group, r);
      std::vector<torch::Tensor> ps;
      std::vector<std::pair<std::string, torch::Tensor>> named;
      for (size_t i = 0; i < init.size(); ++i) {
        ps.push_back(init[i].clone().requires_grad_(true));
        named.emplace_back("t" + std::to_string(i), ps.back());
      }
      GradBuckets buckets(ps, Opts(mb, true, true), &comm);
      buckets.UseDeviceReducer(&reducer);
      ShardedAdamW opt(named, 0.9, 0.999, 1e-8, 1e-2, decay, &buckets, &comm);
      for (const auto& step : coef) {
        for (auto& p : ps)
          if (p.grad().defined()) p.mutable_grad().zero_();
        buckets.BeginBackward(true);
        loss_of(ps, step[size_t(r)]).backward();
        buckets.FinishBackward();
        opt.GradSquaredNorm();  // collective: every worker takes part
        opt.ScaleGrad(0.5);
        opt.Step(1e-2);
      }
      got[size_t(r)] = ps;
      opt.GatherMoments(&got_m[size_t(r)], &got_v[size_t(r)]);
      scatters[size_t(r)] = reducer.reduce_scatters, gathers[size_t(r)] = reducer.allgathers;
      buckets_n[size_t(r)] = buckets.num_buckets();
    });
  for (auto& t : threads) t.join();
  ASSERT_EQ(buckets_n[0], 3);
  for (int r = 0; r < W; ++r) {
    EXPECT_EQ(scatters[size_t(r)], 3 * 3) << "one per bucket per step";
    EXPECT_EQ(gathers[size_t(r)], 3 * 3);
    for (size_t i = 0; i < init.size(); ++i)
      EXPECT_TRUE(torch::equal(got[size_t(r)][i].detach(), ref_p[i].detach())) << "worker " << r << ", tensor " << i;
  }
  ASSERT_EQ(got_m[0].size(), init.size());
  for (size_t i = 0; i < init.size(); ++i) {
    EXPECT_TRUE(torch::equal(got_m[0][i], ref.exp_avg()[i])) << i;
    EXPECT_TRUE(torch::equal(got_v[0][i], ref.exp_avg_sq()[i])) << i;
  }
}

}  // namespace
}  // namespace gdlam::worker
