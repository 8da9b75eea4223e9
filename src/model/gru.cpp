#include "model/gru.h"

#include <cmath>

#include "sage/error.h"

namespace sage::model {

namespace {

using torch::autograd::AutogradContext;
using torch::autograd::variable_list;

inline float sigmoid(float v) { return 1.0f / (1.0f + std::exp(-v)); }

// One layer over x (B, T, I) from h (B, H). Kept per step for the backward, (B, T, 4H): r, z, n
// and W_hn h + b_hn.
class GruLayer : public torch::autograd::Function<GruLayer> {
 public:
  static variable_list forward(AutogradContext* ctx, const torch::Tensor& x, const torch::Tensor& h0,
                               const torch::Tensor& w_ih, const torch::Tensor& w_hh,
                               const torch::Tensor& b_ih, const torch::Tensor& b_hh) {
    // Float32 whatever the caller's autocast: the buffers below are read as floats.
    c10::impl::ExcludeDispatchKeyGuard no_autocast(c10::DispatchKey::AutocastCPU);
    const int64_t B = x.size(0), T = x.size(1), I = x.size(2), H = w_hh.size(1);
    const torch::Tensor input = x.contiguous();
    const torch::Tensor gi = at::addmm(b_ih, input.view({B * T, I}), w_ih.t()).view({B, T, 3 * H});
    torch::Tensor out = torch::empty({B, T, H}, x.options());
    torch::Tensor gates = torch::empty({B, T, 4 * H}, x.options());
    torch::Tensor h = h0.contiguous().clone();
    torch::Tensor gh = torch::empty({B, 3 * H}, x.options());
    const torch::Tensor w_hh_t = w_hh.t();
    const float* gi_p = gi.data_ptr<float>();
    const float* gh_p = gh.data_ptr<float>();
    float* out_p = out.data_ptr<float>();
    float* gates_p = gates.data_ptr<float>();
    float* h_p = h.data_ptr<float>();
    for (int64_t t = 0; t < T; ++t) {
      at::addmm_out(gh, b_hh, h, w_hh_t);
      for (int64_t b = 0; b < B; ++b) {
        const float* a = gi_p + (b * T + t) * 3 * H;
        const float* c = gh_p + b * 3 * H;
        float* g = gates_p + (b * T + t) * 4 * H;
        float* hb = h_p + b * H;
        float* o = out_p + (b * T + t) * H;
        for (int64_t j = 0; j < H; ++j) {
          const float r = sigmoid(a[j] + c[j]);
          const float z = sigmoid(a[H + j] + c[H + j]);
          const float hn = c[2 * H + j];
          const float n = std::tanh(a[2 * H + j] + r * hn);
          const float next = (1 - z) * n + z * hb[j];
          g[j] = r;
          g[H + j] = z;
          g[2 * H + j] = n;
          g[3 * H + j] = hn;
          hb[j] = next;
          o[j] = next;
        }
      }
    }
    ctx->save_for_backward({input, h0.contiguous(), w_ih, w_hh});
    ctx->saved_data["out"] = out.detach();
    ctx->saved_data["gates"] = gates;
    return {out, h};
  }

  static variable_list backward(AutogradContext* ctx, variable_list grads) {
    c10::impl::ExcludeDispatchKeyGuard no_autocast(c10::DispatchKey::AutocastCPU);
    const auto saved = ctx->get_saved_variables();
    const torch::Tensor &x = saved[0], &h0 = saved[1], &w_ih = saved[2], &w_hh = saved[3];
    const torch::Tensor out = ctx->saved_data["out"].toTensor();
    const torch::Tensor gates = ctx->saved_data["gates"].toTensor();
    const int64_t B = x.size(0), T = x.size(1), I = x.size(2), H = w_hh.size(1);
    const torch::Tensor d_out = grads[0].defined() ? grads[0].contiguous() : torch::zeros_like(out);
    torch::Tensor dh = grads[1].defined() ? grads[1].contiguous().clone() : torch::zeros_like(h0);
    torch::Tensor d_gi = torch::empty({B, T, 3 * H}, x.options());
    torch::Tensor d_gh = torch::empty({B, T, 3 * H}, x.options());
    torch::Tensor step = torch::empty({B, 3 * H}, x.options());
    torch::Tensor dh_carry = torch::empty({B, H}, x.options());
    const float* d_out_p = d_out.data_ptr<float>();
    const float* gates_p = gates.data_ptr<float>();
    const float* out_p = out.data_ptr<float>();
    const float* h0_p = h0.data_ptr<float>();
    float* dh_p = dh.data_ptr<float>();
    float* d_gi_p = d_gi.data_ptr<float>();
    float* d_gh_p = d_gh.data_ptr<float>();
    float* step_p = step.data_ptr<float>();
    float* carry_p = dh_carry.data_ptr<float>();
    for (int64_t t = T - 1; t >= 0; --t) {
      for (int64_t b = 0; b < B; ++b) {
        const float* g = gates_p + (b * T + t) * 4 * H;
        const float* prev = t > 0 ? out_p + (b * T + t - 1) * H : h0_p + b * H;
        const float* dy = d_out_p + (b * T + t) * H;
        float* dgi = d_gi_p + (b * T + t) * 3 * H;
        float* dgh = d_gh_p + (b * T + t) * 3 * H;
        float* s = step_p + b * 3 * H;
        for (int64_t j = 0; j < H; ++j) {
          const float r = g[j], z = g[H + j], n = g[2 * H + j], hn = g[3 * H + j];
          const float d = dh_p[b * H + j] + dy[j];
          const float dn = d * (1 - z) * (1 - n * n);  // through tanh
          const float dz = d * (prev[j] - n) * z * (1 - z);
          const float dr = dn * hn * r * (1 - r);
          dgi[j] = dr;
          dgi[H + j] = dz;
          dgi[2 * H + j] = dn;
          s[j] = dgh[j] = dr;
          s[H + j] = dgh[H + j] = dz;
          s[2 * H + j] = dgh[2 * H + j] = dn * r;
          carry_p[b * H + j] = d * z;
        }
      }
      at::addmm_out(dh, dh_carry, step, w_hh);  // the gradient reaching h_{t-1}
    }
    const torch::Tensor previous =
        torch::cat({h0.unsqueeze(1), out.narrow(1, 0, T - 1)}, 1).reshape({B * T, H});
    const torch::Tensor d_gh_rows = d_gh.view({B * T, 3 * H}), d_gi_rows = d_gi.view({B * T, 3 * H});
    return {d_gi_rows.mm(w_ih).view({B, T, I}),
            dh,
            d_gi_rows.t().mm(x.view({B * T, I})),
            d_gh_rows.t().mm(previous),
            d_gi_rows.sum(0),
            d_gh_rows.sum(0)};
  }
};

}  // namespace

bool gru_forward_supports(const torch::Tensor& x) {
  return x.device().is_cpu() && x.scalar_type() == torch::kFloat;
}

std::pair<torch::Tensor, torch::Tensor> gru_forward(torch::nn::GRUImpl& gru, const torch::Tensor& x,
                                                    const torch::Tensor& h0) {
  const auto& o = gru.options;
  if (!o.batch_first() || o.bidirectional() || !o.bias() || o.dropout() != 0 || !gru_forward_supports(x) ||
      x.dim() != 3 || x.size(1) == 0)
    fail("refiner GRU",
         "gru_forward: expected a batch-first unidirectional GRU with biases and "
         "no dropout over a float32 CPU (B, T, I) tensor with T >= 1");
  const int64_t layers = o.num_layers(), B = x.size(0), H = o.hidden_size();
  const std::vector<torch::Tensor> weights = gru.all_weights();  // per layer: w_ih, w_hh, b_ih, b_hh
  torch::Tensor input = x;
  std::vector<torch::Tensor> finals;
  for (int64_t l = 0; l < layers; ++l) {
    torch::Tensor h = h0.defined() ? h0[l] : torch::zeros({B, H}, x.options());
    variable_list outputs = GruLayer::apply(input, h, weights[size_t(4 * l)], weights[size_t(4 * l + 1)],
                                            weights[size_t(4 * l + 2)], weights[size_t(4 * l + 3)]);
    input = outputs[0];
    finals.push_back(outputs[1]);
  }
  return {input, torch::stack(finals)};
}

}  // namespace sage::model
