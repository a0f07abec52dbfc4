// BDPI's two regressions for one-hidden-layer MLPs, fused into one pass per chunk of samples (CPU).
//
// Every env step BDPI fits the Q^A of all critics (Eq. 2) and the actor (Eq. 4-5) for 20
// epochs each. The reference of both fits is sb3_bdpi/bdpi/fits.py (PyTorchFits: autograd and
// Adam's step). Here, for a chunk of 256 samples, the forward pass computes each sample's hidden
// vector in registers (one store, into an L2-sized chunk buffer), the output gradients follow,
// and the backward pass runs hidden block by hidden block over the chunk, so that the gradient
// accumulators of a block stay in registers. Adam (torch's formula) steps after each epoch, on
// the network and its moments packed once per fit and written back to torch's tensors at its end.
//
//  - bdpi_fit_ensemble: N independent networks, each its MSE on its own batch (the critics).
//    The members are independent, so a thread fits its share of members for all epochs
//    without synchronising.
//  - bdpi_fit_cpi: the actor's whole CPI update, critic after critic: each critic's targets
//    made from the actor as the previous fits left it, in the first epoch's forward pass.
//    Threads split the batch; per epoch they meet twice to sum gradients and step.
//  - bdpi_forward: outputs (or softmax probabilities) of N networks, no gradients.
//
// Formulas repeated from Python, each tested against it on the same batch (tests/test_native.py):
//  - the critic loss, fits.critic_loss ............................ SquaredError
//  - the actor loss, fits.actor_loss .............................. SoftmaxSquaredError
//  - the actor's probabilities, policies.bounded_logits + softmax ... softmax_chunk
//  - the flush of tiny actor gradients, policies.GRADIENT_FLUSH ..... SoftmaxSquaredError
//  - the CPI target (Eq. 4-5), targets.actor_target and cpi_weights . CpiTarget
//  - policy shaping (Eq. 3), targets.policy_shaping ................. CpiTarget
//  - Adam, torch.optim.Adam ....................................... adam_step
//
// Layouts are nn.Linear's: w1 (H, I), b1 (H), w2 (A, H), b2 (A), per member for an ensemble.
// Inputs and targets are batch-major: x (..., B, I), target (..., B, A).
// The loss returned is that of the last epoch, before its step, as fits.py computes it.

#include <algorithm>
#include <atomic>
#include <functional>
#include <cmath>
#include <cstdint>
#include <thread>
#include <vector>
#ifdef BDPI_OPENMP
#include <omp.h>
#endif
#if defined(__x86_64__) || defined(__i386__)
#include <immintrin.h>
#define BDPI_X86 1
#endif

namespace {

constexpr float kLogitRange = 40.0f;     // policies.LOGIT_RANGE
constexpr float kGradientFlush = 1e-20f;  // policies.GRADIENT_FLUSH

struct Shape {
  int in, hidden, out;
  int64_t size(int k) const {  // number of elements of w1, b1, w2, b2
    const int64_t sizes[4] = {int64_t(hidden) * in, hidden, int64_t(out) * hidden, out};
    return sizes[k];
  }
};

// Four pointers: w1, b1, w2, b2 (parameters, gradients or Adam moments)
struct Layers {
  float* p[4];
  Layers offset(const Shape& s, int64_t member) const {
    Layers r;
    for (int k = 0; k < 4; ++k) r.p[k] = p[k] + member * s.size(k);
    return r;
  }
};

struct Adam {
  double lr, beta1, beta2, eps, weight_decay;
};

// torch.optim.Adam's update (as its fused CPU kernel computes it) for one tensor
void adam_step(float* param, const float* grad, float* exp_avg, float* exp_avg_sq, int64_t n, double step,
               const Adam& o) {
  const double bias_correction1 = 1.0 - std::pow(o.beta1, step);
  const double bias_correction2_sqrt = std::sqrt(1.0 - std::pow(o.beta2, step));
  const float step_size = float(o.lr / bias_correction1), root_c2 = float(bias_correction2_sqrt);
  const float b2 = float(o.beta2), eps = float(o.eps), wd = float(o.weight_decay);
  const float w1 = float(1.0 - o.beta1), w2 = float(1.0 - o.beta2);  // rounded as torch rounds them
  for (int64_t k = 0; k < n; ++k) {
    float g = grad[k];
    if (wd != 0.0f) g += wd * param[k];
    exp_avg[k] += w1 * (g - exp_avg[k]);  // exp_avg.lerp_(g, 1 - beta1)
    exp_avg_sq[k] = b2 * exp_avg_sq[k] + w2 * g * g;
    param[k] -= step_size * exp_avg[k] / (std::sqrt(exp_avg_sq[k]) / root_c2 + eps);
  }
}


// A vector of floats (GCC/Clang vector extensions): 16 lanes with AVX-512 (1.6x faster than 8
// on the machine of docs/benchmarks.md), else 8 (AVX, or pairs of SSE registers). Hidden layers
// are padded to a multiple of the lanes with zeros (a zero unit has zero output, zero gradient
// and no effect on the loss), so no loop has a remainder.
#if defined(__AVX512F__)
constexpr int kLanes = 16;
#else
constexpr int kLanes = 8;
#endif
typedef float vf __attribute__((vector_size(4 * kLanes)));
typedef int32_t vi __attribute__((vector_size(4 * kLanes)));

typedef float vf4 __attribute__((vector_size(16)));
// Halves added until four lanes are left (under -ffast-math a plain loop over the lanes compiled to
// ~35 shuffles and adds: a quarter of the output layer's time)
inline float horizontal_sum(vf v) {
  constexpr int kQuarters = kLanes / 4;
  vf4 q[kQuarters];
  __builtin_memcpy(q, &v, sizeof v);
  for (int width = kQuarters / 2; width > 0; width /= 2)
    for (int k = 0; k < width; ++k) q[k] += q[k + width];
  return (q[0][0] + q[0][2]) + (q[0][1] + q[0][3]);
}

// e^y = 2^n (1 + q) for y = n ln2 + r, |r| <= ln2 / 2, with q = e^r - 1 = r P(r), P of degree 5
// fitted to (e^r - 1) / r (relative error 1.1e-8, below float's 6e-8); for -87 < y < 88
struct ExpParts {
  vf two_n, q;
};
inline ExpParts exp_parts(vf y) {
  const vi n = __builtin_convertvector(y * 1.44269504f + 128.5f, vi) - 128;  // round(y / ln2): a floor, >= 0 first
  const vf nf = __builtin_convertvector(n, vf);
  const vf r = (y - nf * 0.693145752f) - nf * 1.42860677e-6f;  // ln2 in two parts
  vf q = vf{} + 1.38814253e-3f;
  q = q * r + 8.36904651e-3f;
  q = q * r + 4.16672476e-2f;
  q = q * r + 1.66665065e-1f;
  q = q * r + 4.99999978e-1f;
  q = q * r + 1.00000001f;
  return {(vf)((n + 127) << 23), q * r};
}

inline vf exp_v(vf y) {
  const ExpParts e = exp_parts(y);
  return e.two_n + e.two_n * e.q;
}

// max(lo, min(hi, x)), a NaN x staying NaN. The compilers do not turn the selects into x86's
// minps/maxps (whose operand order keeps the NaN): one instruction each instead of two.
inline vf clamp_v(vf x, float lo, float hi) {
#if defined(__AVX512F__)
  return (vf)_mm512_max_ps(_mm512_set1_ps(lo), _mm512_min_ps(_mm512_set1_ps(hi), (__m512)x));
#elif defined(__AVX__)
  static_assert(kLanes == 8, "8-lane vectors without AVX-512");
  return (vf)_mm256_max_ps(_mm256_set1_ps(lo), _mm256_min_ps(_mm256_set1_ps(hi), (__m256)x));
#else
  x = x > hi ? hi : x;  // in this order NaN stays NaN
  return x < lo ? lo : x;
#endif
}

// tanh(x) = x P(x^2) / Q(x^2) on |x| <= 7.905, P of degree 6 and Q of degree 3: the coefficients
// of the rational approximation Eigen and XLA use. Beyond, the clamped value: 1 - 4 ulps (float's
// tanh reaches 1 at 9.01). Within 5 float ulps of tanh with FMA (the tuned x86 builds), 7 without
// (tests/test_native.py), in 14 arithmetic operations (14 AVX-512 instructions); the expm1 form
// used before took 23 and, compiled with -ffast-math, lost the small |x| (the sum
// 2^n q + (2^n - 1) was reassociated, giving tanh(1e-7) = 1.2e-7).
inline vf tanh_v(vf x) {
  const float c = 7.90531110763549805f;
  x = clamp_v(x, -c, c);
  const vf x2 = x * x;
  vf p = x2 * -2.76076847742355e-16f + 2.00018790482477e-13f;
  p = p * x2 + -8.60467152213735e-11f;
  p = p * x2 + 5.12229709037114e-08f;
  p = p * x2 + 1.48572235717979e-05f;
  p = p * x2 + 6.37261928875436e-04f;
  p = p * x2 + 4.89352455891786e-03f;
  vf q = x2 * 1.19825839466702e-06f + 1.18534705686654e-04f;
  q = q * x2 + 2.26843463243900e-03f;
  q = q * x2 + 4.89352518554385e-03f;
  return x * (p / q);  // not (x p) / q: x p underflows for |x| < 2e-36
}

// One network in the layout of the per-sample pass: layer 1 transposed, (in, vectors), so
// a sample's hidden vector is sum_i x_i w1t[i]; layer 2 as (out, vectors)
struct Packed {
  int in, hidden, out, vectors;
  std::vector<vf> w1t, b1, w2;
  std::vector<float> b2;
  vi last_lanes;  // all ones in the last vector's lanes that hold hidden units, zero in its padding
  explicit Packed(const Shape& s)
      : in(s.in), hidden(s.hidden), out(s.out), vectors((s.hidden + kLanes - 1) / kLanes),
        w1t(size_t(in) * vectors), b1(vectors), w2(size_t(out) * vectors), b2(out) {
    for (int k = 0; k < kLanes; ++k) last_lanes[k] = (vectors - 1) * kLanes + k < hidden ? -1 : 0;
  }

  // From nn.Linear layouts (parameters or Adam moments). The padding units stay zero: the vectors
  // start zeroed, pack skips them and Adam leaves a zero with a zero gradient at zero.
  void pack(const Layers& p) {
    const int stride = vectors * kLanes;
    float* w1 = lanes(w1t);
    for (int i = 0; i < in; ++i)
      for (int j = 0; j < hidden; ++j) w1[i * stride + j] = p.p[0][int64_t(j) * in + i];
    std::copy(p.p[1], p.p[1] + hidden, lanes(b1));
    for (int a = 0; a < out; ++a) {
      const float* row = p.p[2] + int64_t(a) * hidden;
      std::copy(row, row + hidden, lanes(w2) + a * stride);
    }
    std::copy(p.p[3], p.p[3] + out, b2.begin());
  }
  // To nn.Linear layouts (parameters, moments or gradients, at the end of a fit)
  void unpack(const Layers& g) const {
    const int stride = vectors * kLanes;
    const float* w1 = lanes(w1t);
    for (int j = 0; j < hidden; ++j)
      for (int i = 0; i < in; ++i) g.p[0][int64_t(j) * in + i] = w1[i * stride + j];
    std::copy(lanes(b1), lanes(b1) + hidden, g.p[1]);
    for (int a = 0; a < out; ++a) {
      const float* row = lanes(w2) + a * stride;
      std::copy(row, row + hidden, g.p[2] + int64_t(a) * hidden);
    }
    std::copy(b2.begin(), b2.end(), g.p[3]);
  }
  static float* lanes(std::vector<vf>& v) { return reinterpret_cast<float*>(v.data()); }
  static const float* lanes(const std::vector<vf>& v) { return reinterpret_cast<const float*>(v.data()); }
  void zero() {
    for (auto* v : {&w1t, &b1, &w2}) std::fill(v->begin(), v->end(), vf{});
    std::fill(b2.begin(), b2.end(), 0.0f);
  }
  void add(const Packed& other) {
    for (size_t k = 0; k < w1t.size(); ++k) w1t[k] += other.w1t[k];
    for (size_t k = 0; k < b1.size(); ++k) b1[k] += other.b1[k];
    for (size_t k = 0; k < w2.size(); ++k) w2[k] += other.w2[k];
    for (int a = 0; a < out; ++a) b2[a] += other.b2[a];
  }
};

// Adam on networks in the packed layout (parameters, gradient and moments packed alike): the
// same elementwise update, so a fit can stay packed from its first epoch to its last. Padding
// units have zero gradients and zero moments, so they stay zero.
void adam_step(Packed& param, const Packed& grad, Packed& exp_avg, Packed& exp_avg_sq, double step, const Adam& o) {
  const auto each = [&](auto field, int64_t n) {
    adam_step(Packed::lanes(param.*field), Packed::lanes(grad.*field), Packed::lanes(exp_avg.*field),
              Packed::lanes(exp_avg_sq.*field), n, step, o);
  };
  each(&Packed::w1t, int64_t(param.w1t.size()) * kLanes);
  each(&Packed::b1, int64_t(param.b1.size()) * kLanes);
  each(&Packed::w2, int64_t(param.w2.size()) * kLanes);
  adam_step(param.b2.data(), grad.b2.data(), exp_avg.b2.data(), exp_avg_sq.b2.data(), param.out, step, o);
}

constexpr int kChunk = 256;  // samples per forward/backward block: their hidden vectors stay in L2

// A thread's working memory: gradient accumulators (packed like the network), and the hidden
// vectors and output gradients of one chunk of samples
struct Scratch {
  Packed grad;
  std::vector<vf> h;      // (kChunk, vectors)
  std::vector<float> e;   // (kChunk, out): the outputs, then d loss / d output
  std::vector<vf> probs;  // (kChunk, out), in whole vectors: the softmax's probabilities
  explicit Scratch(const Shape& s)
      : grad(s), h(size_t(kChunk) * grad.vectors), e(size_t(kChunk) * s.out),
        probs((size_t(kChunk) * s.out + kLanes - 1) / kLanes) {}
};

// Input and output sizes, fixed at compile time for the common shapes (so that the loops over
// them unroll and the gradient accumulators live in registers), else read at run time
template <int kIn, int kOut>
struct Dims {
  int in_, out_;
  int in() const { return kIn > 0 ? kIn : in_; }
  int out() const { return kOut > 0 ? kOut : out_; }
};
constexpr int kMaxDims = 64;  // inputs and outputs at most (checked by the caller)

// Forward of kSamples samples: h = tanh(W1 x + b1) into h (kSamples, vectors), o = W2 h + b2 into
// out (kSamples, out). Several samples per pass over the weights interleave independent tanh
// chains (4: ~5% faster than 1 on the critic fit)
template <int kIn, int kOut, int kSamples>
inline void forward_samples(const Packed& net, Dims<kIn, kOut> dims, const float* x, bool relu, vf* h, float* out) {
  const int V = net.vectors, I = dims.in(), A = dims.out();
  constexpr int kI = kIn > 0 ? kIn : kMaxDims;
  vf xv[kSamples][kI];  // the inputs, broadcast once per sample
  for (int s = 0; s < kSamples; ++s)
    for (int i = 0; i < I; ++i) xv[s][i] = vf{} + x[s * I + i];
  for (int v = 0; v < V; ++v) {
    vf acc[kSamples];
    for (int s = 0; s < kSamples; ++s) acc[s] = net.b1[v];
    for (int i = 0; i < I; ++i) {
      const vf w = net.w1t[size_t(i) * V + v];
      for (int s = 0; s < kSamples; ++s) acc[s] += w * xv[s][i];
    }
    for (int s = 0; s < kSamples; ++s)
      h[size_t(s) * V + v] = relu ? (acc[s] < 0.0f ? 0.0f : acc[s]) : tanh_v(acc[s]);  // relu(NaN) = NaN
  }
  // A padding unit computes 0 * x: NaN for an infinite input, which the output sum would spread
  if (net.hidden % kLanes)
    for (int s = 0; s < kSamples; ++s) h[size_t(s) * V + V - 1] = (vf)((vi)h[size_t(s) * V + V - 1] & net.last_lanes);
  for (int s = 0; s < kSamples; ++s) {
    const vf* hb = h + size_t(s) * V;
    for (int a = 0; a < A; ++a) {
      const vf* __restrict w = net.w2.data() + size_t(a) * V;
      vf acc0{}, acc1{};  // two chains of multiply-adds: the latency of one set the pace
      int v = 0;
      for (; v + 2 <= V; v += 2) { acc0 += w[v] * hb[v]; acc1 += w[v + 1] * hb[v + 1]; }
      if (v < V) acc0 += w[v] * hb[v];
      out[size_t(s) * A + a] = horizontal_sum(acc0 + acc1) + net.b2[a];
    }
  }
}

// Forward of n samples, 4 at a time
template <int kIn, int kOut>
void forward_chunk(const Packed& net, Dims<kIn, kOut> dims, const float* x, int n, bool relu, vf* h, float* out) {
  const int V = net.vectors, I = dims.in(), A = dims.out();
  constexpr int kSamples = 4;
  int b = 0;
  for (; b + kSamples <= n; b += kSamples)
    forward_samples<kIn, kOut, kSamples>(net, dims, x + int64_t(b) * I, relu, h + size_t(b) * V, out + size_t(b) * A);
  for (; b < n; ++b)
    forward_samples<kIn, kOut, 1>(net, dims, x + int64_t(b) * I, relu, h + size_t(b) * V, out + size_t(b) * A);
}

// The loss and gradients of `n` (<= kChunk) samples, added to k.grad. output_gradient(e, k)
// turns the outputs e (n, out) into d loss / d output in place and returns their squared error.
template <int kIn, int kOut, class OutputGradient>
double chunk_pass(const Packed& net, Dims<kIn, kOut> dims, const float* x, int n, bool relu, Scratch& k,
                  OutputGradient output_gradient) {
  const int V = net.vectors, I = dims.in(), A = dims.out();
  constexpr int kI = kIn > 0 ? kIn : kMaxDims, kA = kOut > 0 ? kOut : kMaxDims;
  forward_chunk(net, dims, x, n, relu, k.h.data(), k.e.data());
  const double squared_error = output_gradient(n, k);
  for (int b = 0; b < n; ++b)
    for (int a = 0; a < A; ++a) k.grad.b2[a] += k.e[size_t(b) * A + a];
  // Backward, hidden block by hidden block, so that its gradients accumulate in registers:
  // d = (W2^T e) * f'(h); dW2 += e h^T; db1 += d; dW1 += d x^T
  for (int v = 0; v < V; ++v) {
    vf w2[kA], g_w2[kA], g_w1[kI];
    for (int a = 0; a < A; ++a) {
      w2[a] = net.w2[size_t(a) * V + v];
      g_w2[a] = k.grad.w2[size_t(a) * V + v];
    }
    for (int i = 0; i < I; ++i) g_w1[i] = k.grad.w1t[size_t(i) * V + v];
    vf g_b1 = k.grad.b1[v];
    for (int b = 0; b < n; ++b) {
      const vf h = k.h[size_t(b) * V + v];
      const float* eb = k.e.data() + size_t(b) * A;
      const float* xb = x + int64_t(b) * I;
      vf d{};
      for (int a = 0; a < A; ++a) {
        d += w2[a] * eb[a];
        g_w2[a] += h * eb[a];
      }
      d = relu ? (h > 0.0f ? d : 0.0f) : d * (1.0f - h * h);
      g_b1 += d;
      for (int i = 0; i < I; ++i) g_w1[i] += d * xb[i];
    }
    for (int a = 0; a < A; ++a) k.grad.w2[size_t(a) * V + v] = g_w2[a];
    for (int i = 0; i < I; ++i) k.grad.w1t[size_t(i) * V + v] = g_w1[i];
    k.grad.b1[v] = g_b1;
  }
  return squared_error;
}

// f(dims) with the sizes fixed at compile time for the common shapes, else read at run time
template <class F>
void with_dims(const Packed& net, F f) {
  switch (net.in * 100 + net.out) {
    case 402: f(Dims<4, 2>{}); break;  // CartPole
    case 804: f(Dims<8, 4>{}); break;  // LunarLander
    case 603: f(Dims<6, 3>{}); break;  // Acrobot
    case 203: f(Dims<2, 3>{}); break;  // MountainCar
    default: f(Dims<0, 0>{net.in, net.out});
  }
}

// The loss and gradients of all samples [0, n), in chunks
template <class OutputGradient>
double samples_pass(const Packed& net, const float* x, int n, bool relu, Scratch& k, OutputGradient output_gradient) {
  double squared_error = 0.0;
  with_dims(net, [&](auto dims) {
    for (int begin = 0; begin < n; begin += kChunk) {
      const int size = std::min(kChunk, n - begin);
      squared_error += chunk_pass(net, dims, x + int64_t(begin) * net.in, size, relu, k,
                                  [&](int size, Scratch& k) { return output_gradient(begin, size, k); });
    }
  });
  return squared_error;
}

// softmax(bounded logits) of n samples' logits z (n, A) into k.probs, as policies.Actor's
// bounded_logits and torch.softmax compute it; the chunk's exponentials at once, in vectors
inline float* softmax_chunk(const float* z, int n, int A, Scratch& k) {
  float* p = reinterpret_cast<float*>(k.probs.data());  // also written as vectors below
  for (int b = 0; b < n; ++b) {  // p <- bounded logits minus their maximum, in [-40, 0]
    float z_max = z[b * A];
    for (int a = 1; a < A; ++a) z_max = std::max(z_max, z[b * A + a]);
    for (int a = 0; a < A; ++a) p[b * A + a] = std::max(z[b * A + a] - z_max, -kLogitRange);
  }
  const int vectors = (n * A + kLanes - 1) / kLanes;
  for (int j = n * A; j < vectors * kLanes; ++j) p[j] = 0.0f;
  for (int v = 0; v < vectors; ++v) k.probs[v] = exp_v(k.probs[v]);
  for (int b = 0; b < n; ++b) {
    float total = 0.0f;
    for (int a = 0; a < A; ++a) total += p[b * A + a];
    for (int a = 0; a < A; ++a) p[b * A + a] /= total;
  }
  return p;
}

// Squared error of the critic's outputs (fits.critic_loss); e <- scale (e - t), its gradient
struct SquaredError {
  const float* targets;  // (B, out)
  int n_out;
  float scale;
  double operator()(int begin, int n, Scratch& k) const {
    const float* target = targets + int64_t(begin) * n_out;
    double sums[8] = {};  // independent partial sums: one dependent chain of adds would set the pace
    const int size = n * n_out;
    for (int j = 0; j < size; ++j) {
      const float e = k.e[j] - target[j];
      sums[j % 8] += double(e) * e;
      k.e[j] = e * scale;
    }
    double sum = 0.0;
    for (double part : sums) sum += part;
    return sum;
  }
};

// The actor's CPI target (Eq. 4-5) of n rows, from its probabilities p (n, A), as
// sb3_bdpi.bdpi.targets.actor_target computes it:
// a p + c Gamma(q) + b p * advice / (p . advice), with p itself where p . advice = 0
// (denormals flushed: also where p . advice < 1.2e-38, which torch would still divide by)
struct CpiTarget {
  const float* q;       // (rows, A): Q^A of the critic each row was sampled for
  const float* advice;  // (rows, A): pi_src, or null (b = 0)
  float a, b, c;
  void operator()(const float* p, int64_t row, int n, int A, float* target) const {
    for (int s = 0; s < n; ++s) {
      const float* qs = q + (row + s) * A;
      const float* ps = p + int64_t(s) * A;
      float* ts = target + int64_t(s) * A;
      int greedy = 0;  // torch.argmax: the first maximum, a NaN counting as the maximum
      for (int k = 1; k < A; ++k)
        if (!std::isnan(qs[greedy]) && (qs[k] > qs[greedy] || std::isnan(qs[k]))) greedy = k;
      for (int k = 0; k < A; ++k) ts[k] = a * ps[k] + (k == greedy ? c : 0.0f);
      if (b > 0.0f) {
        const float* adv = advice + (row + s) * A;
        float dot = 0.0f;
        for (int k = 0; k < A; ++k) dot += ps[k] * adv[k];
        for (int k = 0; k < A; ++k)
          ts[k] += b * (dot > 0.0f ? ps[k] * adv[k] / std::max(dot, 1.17549435e-38f) : ps[k]);
      }
    }
  }
};

// Squared error of softmax(bounded logits) (fits.actor_loss); logits <- its gradient, as autograd
// computes it through policies.Actor (gradients below policies.GRADIENT_FLUSH flushed to zero,
// none where the bound of policies.bounded_logits holds). With `cpi`, the targets are first
// made from these very probabilities (the first epoch of a CPI fit: its forward pass is the
// one the target needs).
struct SoftmaxSquaredError {
  float* targets;  // (B, out); written only with `cpi`
  int n_out;
  float scale;
  const CpiTarget* cpi = nullptr;
  int64_t row = 0;  // of targets[0], in the rows of cpi's q and advice
  double operator()(int begin, int n, Scratch& k) const {
    const int A = n_out;
    float* target = targets + int64_t(begin) * A;
    float* __restrict z = k.e.data();
    const float* __restrict p = softmax_chunk(z, n, A, k);
    if (cpi) (*cpi)(p, row + begin, n, A, target);
    double sum = 0.0;
    for (int b = 0; b < n; ++b) {
      const float* pb = p + b * A;
      float* zb = z + b * A;
      float g[kMaxDims], dot = 0.0f;
      for (int a = 0; a < A; ++a) {
        const float e = pb[a] - target[b * A + a];
        sum += double(e) * e;
        g[a] = e * scale;
        dot += g[a] * pb[a];
      }
      float z_max = zb[0];
      for (int a = 1; a < A; ++a) z_max = std::max(z_max, zb[a]);
      for (int a = 0; a < A; ++a) {
        const float grad = pb[a] * (g[a] - dot);
        zb[a] = (zb[a] < z_max - kLogitRange || std::fabs(grad) < kGradientFlush) ? 0.0f : grad;
      }
    }
    return sum;
  }
};

// Denormal numbers are ~90x slower on x86; the fit's own threads flush them (MXCSR is
// per thread, and the caller's is restored)
struct FlushDenormals {
#ifdef BDPI_X86
  unsigned int saved = _mm_getcsr();
  FlushDenormals() { _mm_setcsr(saved | 0x8040); }  // FTZ | DAZ
  ~FlushDenormals() { _mm_setcsr(saved); }
#endif
};

#ifdef BDPI_OPENMP
// Threads come from the OpenMP runtime torch already uses (the same libgomp.so.1 is loaded
// once per process): a thread pool of our own would compete for the cores with torch's idle
// workers, which spin for a while after each parallel torch operation.

// work(thread, team size, barrier) on every thread of a team of (at most) n_threads
template <class Work>
void run_threads(int n_threads, Work work) {
#pragma omp parallel num_threads(n_threads)
  {
    work(omp_get_thread_num(), omp_get_num_threads(), [] {
#pragma omp barrier
    });
  }
}
#else
// A barrier for a few threads of our own: spins briefly, then yields the core
class Barrier {
 public:
  explicit Barrier(int n) : n_(n) {}
  void operator()() {
    const int generation = generation_.load(std::memory_order_acquire);
    if (count_.fetch_add(1, std::memory_order_acq_rel) == n_ - 1) {
      count_.store(0, std::memory_order_relaxed);
      generation_.fetch_add(1, std::memory_order_release);
      return;
    }
    for (int spins = 0; generation_.load(std::memory_order_acquire) == generation; ++spins) {
      if (spins < 4000) {
#ifdef BDPI_X86
        _mm_pause();
#endif
      } else {
        std::this_thread::yield();
      }
    }
  }

 private:
  const int n_;
  std::atomic<int> count_{0}, generation_{0};
};

template <class Work>
void run_threads(int n_threads, Work work) {
  Barrier barrier(n_threads);
  std::vector<std::thread> threads;
  for (int t = 1; t < n_threads; ++t) threads.emplace_back([&, t] { work(t, n_threads, std::ref(barrier)); });
  work(0, n_threads, std::ref(barrier));
  for (auto& thread : threads) thread.join();
}
#endif

// One network, fitted to softmax targets group after group: rows [g B, (g + 1) B) for
// `epochs` Adam steps, then the next group. Threads split each group's rows; per epoch they meet
// twice, to sum gradients and step. With `cpi`, a group's targets are made from the network as
// the previous groups' fits left it. Returns the mean over groups of their last epoch's MSE.
double fit_softmax_groups(int n_groups, const Shape& s, int batch, const float* x, float* target,
                          const CpiTarget* cpi, float** params, float** grads, float** exp_avg, float** exp_avg_sq,
                          int epochs, double step, const Adam& adam, bool relu, int n_threads) {
  const Layers param{{params[0], params[1], params[2], params[3]}}, grad{{grads[0], grads[1], grads[2], grads[3]}};
  const Layers m{{exp_avg[0], exp_avg[1], exp_avg[2], exp_avg[3]}};
  const Layers v{{exp_avg_sq[0], exp_avg_sq[1], exp_avg_sq[2], exp_avg_sq[3]}};
  const float scale = 2.0f / float(int64_t(s.out) * batch);
  n_threads = std::max(1, std::min(n_threads, batch / 64 + 1));
  std::vector<Scratch> scratch(n_threads, Scratch(s));
  Packed net(s), net_m(s), net_v(s);
  std::vector<double> losses(n_threads, 0.0);
  double loss_sum = 0.0;
  net.pack(param);
  net_m.pack(m);
  net_v.pack(v);

  run_threads(n_threads, [&](int t, int team, auto barrier) {
    FlushDenormals flush;
    Scratch& k = scratch[t];
    const int begin = int(int64_t(batch) * t / team), end = int(int64_t(batch) * (t + 1) / team);
    for (int g = 0; g < n_groups; ++g) {
      const int64_t first = int64_t(g) * batch + begin;  // this thread's first row
      for (int epoch = 0; epoch < epochs; ++epoch) {
        k.grad.zero();
        const SoftmaxSquaredError error{target + first * s.out, s.out, scale, epoch == 0 ? cpi : nullptr, first};
        losses[t] = samples_pass(net, x + first * s.in, end - begin, relu, k, error);
        barrier();
        if (t == 0) {  // sum the threads' gradients, then one Adam step
          for (int other = 1; other < team; ++other) k.grad.add(scratch[other].grad);
          adam_step(net, k.grad, net_m, net_v, step + double(g) * epochs + epoch + 1, adam);
          if (epoch == epochs - 1) {
            double total = 0.0;
            for (int other = 0; other < team; ++other) total += losses[other];
            loss_sum += total / (double(s.out) * batch);
          }
        }
        barrier();
      }
    }
  });
  net.unpack(param);
  net_m.unpack(m);
  net_v.unpack(v);
  scratch[0].grad.unpack(grad);  // the last epoch's gradient, as torch leaves it
  return loss_sum / std::max(1, n_groups);
}

}  // namespace

extern "C" {


int bdpi_fused_fit_version() { return 4; }

// 1 if built with fused multiply-adds (tanh within 5 ulps; 7 without)
int bdpi_fused_fit_fma() {
#ifdef __FMA__
  return 1;
#else
  return 0;
#endif
}

// Outputs (N, B, out) of n_members networks, each on its own inputs x (N, B, in); with
// `softmax`, the probabilities softmax(bounded logits). params: 4 pointers to the (N, ...)
// tensors. Returns 0, or -1 if n_in or n_out is too large.
int bdpi_forward(int n_members, int n_in, int n_hidden, int n_out, int batch, const float* x, float** params,
                 float* out, int relu, int softmax, int n_threads) {
  if (n_in > kMaxDims || n_out > kMaxDims) return -1;
  const Shape s{n_in, n_hidden, n_out};
  const Layers param{{params[0], params[1], params[2], params[3]}};
  const int chunks = (batch + kChunk - 1) / kChunk, items = n_members * chunks;  // (member, chunk) pairs
  run_threads(std::max(1, std::min(n_threads, items)), [&](int t, int team, auto) {
    FlushDenormals flush;
    Packed net(s);
    Scratch k(s);
    int packed = -1;
    for (int item = t; item < items; item += team) {
      const int member = item / chunks, begin = (item % chunks) * kChunk, n = std::min(kChunk, batch - begin);
      if (member != packed) net.pack(param.offset(s, packed = member));
      const int64_t row = int64_t(member) * batch + begin;
      float* o = out + row * n_out;
      with_dims(net, [&](auto dims) { forward_chunk(net, dims, x + row * n_in, n, relu != 0, k.h.data(), o); });
      if (softmax) {
        const float* p = softmax_chunk(o, n, n_out, k);
        std::copy(p, p + int64_t(n) * n_out, o);
      }
    }
  });
  return 0;
}

// Fit each of n_members networks to its own targets for `epochs` Adam steps.
// params/grads/exp_avg/exp_avg_sq: 4 pointers each to the ensemble's (N, ...) tensors.
// Returns the sum over members of each member's MSE in the last epoch; -1 if n_in or n_out is
// too large.
double bdpi_fit_ensemble(int n_members, int n_in, int n_hidden, int n_out, int batch, const float* x,
                         const float* target, float** params, float** grads, float** exp_avg, float** exp_avg_sq,
                         int epochs, double step, double lr, double beta1, double beta2, double eps,
                         double weight_decay, int relu, int n_threads) {
  if (n_in > kMaxDims || n_out > kMaxDims) return -1.0;
  const Shape s{n_in, n_hidden, n_out};
  const Adam adam{lr, beta1, beta2, eps, weight_decay};
  const Layers param{{params[0], params[1], params[2], params[3]}}, grad{{grads[0], grads[1], grads[2], grads[3]}};
  const Layers m{{exp_avg[0], exp_avg[1], exp_avg[2], exp_avg[3]}};
  const Layers v{{exp_avg_sq[0], exp_avg_sq[1], exp_avg_sq[2], exp_avg_sq[3]}};
  const float scale = 2.0f / float(int64_t(n_out) * batch);
  n_threads = std::max(1, std::min(n_threads, n_members));
  std::vector<double> losses(n_members, 0.0);

  run_threads(n_threads, [&](int t, int team, auto) {
    FlushDenormals flush;
    Packed net(s), net_m(s), net_v(s);
    Scratch k(s);
    for (int member = t; member < n_members; member += team) {
      const Layers p = param.offset(s, member), pm = m.offset(s, member), pv = v.offset(s, member);
      const float* xs = x + int64_t(member) * batch * n_in;
      const float* ts = target + int64_t(member) * batch * n_out;
      net.pack(p);
      net_m.pack(pm);
      net_v.pack(pv);
      for (int epoch = 0; epoch < epochs; ++epoch) {
        k.grad.zero();
        const double loss = samples_pass(net, xs, batch, relu, k, SquaredError{ts, n_out, scale});
        losses[member] = loss / (double(n_out) * batch);
        adam_step(net, k.grad, net_m, net_v, step + epoch + 1, adam);
      }
      net.unpack(p);
      net_m.unpack(pm);
      net_v.unpack(pv);
      k.grad.unpack(grad.offset(s, member));  // the last epoch's gradient, as torch leaves it
    }
  });
  double total = 0.0;
  for (double loss : losses) total += loss;
  return total;
}

// The actor's CPI update (Eq. 4-5) towards n_groups critics, one after the other: group g's
// targets (rows [g B, (g + 1) B) of x, q and advice) are made from the actor as fitted towards
// groups 0..g-1, written to target (n_groups B, out), then fitted for `epochs` Adam steps.
// advice: null without (b must be 0 then). Returns the mean over groups of their last epoch's
// MSE; -1 if n_in or n_out is too large.
double bdpi_fit_cpi(int n_groups, int n_in, int n_hidden, int n_out, int batch, const float* x, const float* q,
                    const float* advice, double a, double b, double c, float* target, float** params, float** grads,
                    float** exp_avg, float** exp_avg_sq, int epochs, double step, double lr, double beta1,
                    double beta2, double eps, double weight_decay, int relu, int n_threads) {
  if (n_in > kMaxDims || n_out > kMaxDims || (b > 0.0 && advice == nullptr)) return -1.0;
  const Adam adam{lr, beta1, beta2, eps, weight_decay};
  const CpiTarget cpi{q, advice, float(a), float(b), float(c)};
  return fit_softmax_groups(n_groups, Shape{n_in, n_hidden, n_out}, batch, x, target, &cpi, params, grads, exp_avg,
                            exp_avg_sq, epochs, step, adam, relu != 0, n_threads);
}

}  // extern "C"
