"""Each network against a forward pass computed by hand in numpy, with tiny fixed weights.

The numpy versions below are written from the definitions (Keras' layers), not from the torch
code: attention as softmax(q kᵀ/√D) v per head with explicit projections, a kernel-size-1
convolution as a sum over its input channels, layer norm over the channel axis, average pooling
over the stated axis.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from models.encoder import (
    EncoderConfig,
    EncoderNet,
    MultiHeadSelfAttention,
    NormPlacement,
    PointwiseConv1d,
    Pooling,
)
from models.kin import KinConfig, KinMLP
from models.mapping import Activation, MappingConfig, MappingMLP

torch.set_num_threads(1)


# -- numpy reference --------------------------------------------------------------------------
def np_layer_norm(x, g, b, eps):
    mu = x.mean(axis=-1, keepdims=True)
    var = ((x - mu) ** 2).mean(axis=-1, keepdims=True)
    return (x - mu) / np.sqrt(var + eps) * g + b


def np_softmax(s):
    e = np.exp(s - s.max(axis=-1, keepdims=True))
    return e / e.sum(axis=-1, keepdims=True)


def np_mha(x, sd, prefix, H, D):
    """Keras MultiHeadAttention(num_heads=H, key_dim=D)(x, x) for one sequence x (T, C)."""
    T = x.shape[0]
    W = {k: sd[f"{prefix}.{k}"] for k in ("q.weight", "q.bias", "k.weight", "k.bias",
                                          "v.weight", "v.bias", "o.weight", "o.bias")}
    q = (x @ W["q.weight"].T + W["q.bias"]).reshape(T, H, D)
    k = (x @ W["k.weight"].T + W["k.bias"]).reshape(T, H, D)
    v = (x @ W["v.weight"].T + W["v.bias"]).reshape(T, H, D)
    out = np.zeros((T, H, D))
    for h in range(H):
        scores = np.array([[q[i, h] @ k[j, h] for j in range(T)] for i in range(T)]) / np.sqrt(D)
        p = np_softmax(scores)  # over the keys j
        for i in range(T):
            out[i, h] = sum(p[i, j] * v[j, h] for j in range(T))
    return out.reshape(T, H * D) @ W["o.weight"].T + W["o.bias"]


def np_conv1d_k1(x, w, b):
    """Conv1D(kernel_size=1) over time: out[t, o] = Σ_c w[o, c] x[t, c] + b[o]."""
    T, cin = x.shape
    out = np.zeros((T, w.shape[0]))
    for t in range(T):
        for o in range(w.shape[0]):
            out[t, o] = sum(w[o, c] * x[t, c] for c in range(cin)) + b[o]
    return out


def np_encoder(x, sd, cfg: EncoderConfig):
    """The Keras example's model for one window x (T, C) → one value."""
    H, D, eps = cfg.num_heads, cfg.key_dim, cfg.ln_eps
    for i in range(cfg.num_blocks):
        p = f"blocks.{i}"

        def ln(y, n):
            return np_layer_norm(y, sd[f"{p}.norm{n}.weight"], sd[f"{p}.norm{n}.bias"], eps)

        def ff(y):
            h = np.maximum(np_conv1d_k1(y, sd[f"{p}.ff1.weight"], sd[f"{p}.ff1.bias"]), 0)
            return np_conv1d_k1(h, sd[f"{p}.ff2.weight"], sd[f"{p}.ff2.bias"])

        if cfg.norm is NormPlacement.PRE:
            res = x + np_mha(ln(x, 1), sd, f"{p}.attn", H, D)
            x = res + ff(ln(res, 2))
        else:
            res = x + ln(np_mha(x, sd, f"{p}.attn", H, D), 1)
            x = res + ln(ff(res), 2)
    pooled = x.mean(axis=1) if cfg.pooling is Pooling.CHANNELS else x.mean(axis=0)
    h = pooled
    for j in range(len(cfg.mlp_units)):
        h = np.maximum(h @ sd[f"hidden.{j}.weight"].T + sd[f"hidden.{j}.bias"], 0)
    return (h @ sd["out.weight"].T + sd["out.bias"])[0]


def randomise(module: torch.nn.Module, seed: int, scale: float = 0.5) -> dict[str, np.ndarray]:
    """Fill every parameter with small fixed random values (layer norms too); return them."""
    rng = np.random.default_rng(seed)
    with torch.no_grad():
        for p in module.parameters():
            p.copy_(torch.as_tensor(rng.uniform(-scale, scale, p.shape), dtype=torch.float32))
    return {k: v.detach().double().numpy() for k, v in module.state_dict().items()}


TINY = dict(key_dim=3, num_heads=2, ff_dim=2, num_blocks=2, mlp_units=(4,), dropout=0.0,
            mlp_dropout=0.0)


# -- encoder ----------------------------------------------------------------------------------
@pytest.mark.parametrize("norm", list(NormPlacement))
@pytest.mark.parametrize("pooling", list(Pooling))
@pytest.mark.parametrize("channels", [1, 2])
def test_encoder_matches_hand_computed_forward(norm, pooling, channels):
    cfg = EncoderConfig(**TINY, norm=norm, pooling=pooling, channels=channels)
    T = 5
    net = EncoderNet(T, cfg)
    sd = randomise(net, seed=1)
    x = np.random.default_rng(2).uniform(-1, 1, (3, T, channels))
    want = np.array([np_encoder(xi, sd, cfg) for xi in x])
    xt = torch.as_tensor(x, dtype=torch.float32)
    net.eval()
    with torch.no_grad():
        got_eval = net(xt)[:, 0].double().numpy()  # the inference plan where C = 1
        got_modules = net.forward_modules(xt)[:, 0].double().numpy()
    net.train()  # dropout 0: the training path computes the same function
    with torch.no_grad():
        got_train = net(xt)[:, 0].double().numpy()
    for got in (got_eval, got_modules, got_train):
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("channels,key_dim,folded", [(1, 4, True), (2, 3, True), (3, 2, False), (2, 3, False)])
def test_attention_matches_hand_computed(channels, key_dim, folded):
    attn = MultiHeadSelfAttention(channels, num_heads=2, key_dim=key_dim, dropout=0.0, folded=folded)
    sd = randomise(attn, seed=3)
    sd = {f"a.{k}": v for k, v in sd.items()}
    x = np.random.default_rng(4).uniform(-1, 1, (2, 6, channels))
    want = np.stack([np_mha(xi, sd, "a", 2, key_dim) for xi in x])
    for mode in (True, False):
        attn.train(mode)
        with torch.no_grad():
            got = attn(torch.as_tensor(x, dtype=torch.float32)).double().numpy()
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)


def test_univariate_attention_dropout_branch_is_the_same_function():
    """With a dropout rate of ~0 the training branch (row sums kept explicit) equals numpy."""
    attn = MultiHeadSelfAttention(1, num_heads=3, key_dim=5, dropout=1e-12)
    sd = {f"a.{k}": v for k, v in randomise(attn, seed=5).items()}
    x = np.random.default_rng(6).uniform(-1, 1, (2, 7, 1))
    attn.train()
    with torch.no_grad():
        got = attn(torch.as_tensor(x, dtype=torch.float32)).double().numpy()
    want = np.stack([np_mha(xi, sd, "a", 3, 5) for xi in x])
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)


def test_folded_attention_has_the_same_gradients():
    torch.manual_seed(0)
    a = MultiHeadSelfAttention(1, num_heads=2, key_dim=8, folded=True)
    b = MultiHeadSelfAttention(1, num_heads=2, key_dim=8, folded=False)
    randomise(a, seed=7)
    b.load_state_dict(a.state_dict())
    x = torch.randn(4, 6, 1, dtype=torch.float32)
    for m in (a, b):
        (m(x) ** 2).sum().backward()
    for (name, pa), (_, pb) in zip(a.named_parameters(), b.named_parameters()):
        # k.bias only shifts every score of a query by the same amount, which the softmax
        # cancels: its true gradient is 0, and the folded form does not even use it (None)
        ga = torch.zeros_like(pa) if pa.grad is None else pa.grad
        torch.testing.assert_close(ga, pb.grad, rtol=1e-4, atol=1e-5, msg=name)
    assert a.k.bias.grad is None and float(b.k.bias.grad.abs().max()) < 1e-5


def test_pointwise_conv_is_a_kernel_size_1_conv1d():
    pw = PointwiseConv1d(3, 2)
    randomise(pw, seed=8)
    conv = torch.nn.Conv1d(3, 2, kernel_size=1)
    with torch.no_grad():
        conv.weight.copy_(pw.weight[..., None])
        conv.bias.copy_(pw.bias)
    x = torch.randn(2, 5, 3)  # (B, T, C)
    with torch.no_grad():
        torch.testing.assert_close(pw(x), conv(x.transpose(1, 2)).transpose(1, 2))


def test_parameter_counts_match_the_keras_example():
    """keras-io's summary (input (500, 1)): 7169 per MultiHeadAttention, 2 per LayerNorm,
    8 and 5 per Conv1D, Dense(128) 64128; its 2-class output (258) becomes 1 unit (129)."""
    net = EncoderNet(500, EncoderConfig())
    blk = net.blocks[0]
    assert sum(p.numel() for p in blk.attn.parameters()) == 7169
    assert sum(p.numel() for p in blk.norm1.parameters()) == 2
    assert sum(p.numel() for p in blk.ff1.parameters()) == 8
    assert sum(p.numel() for p in blk.ff2.parameters()) == 5
    assert sum(p.numel() for p in net.hidden.parameters()) == 64128
    assert sum(p.numel() for p in net.parameters()) == 93130 - 258 + 129


@pytest.mark.parametrize("norm", list(NormPlacement))
def test_univariate_blocks_only_add_a_constant(norm):
    """With C = 1 a layer norm outputs its bias whatever its input (x − mean = 0 over one
    channel), so every block reduces to x + c: the documented degeneracy of this design."""
    net = EncoderNet(8, EncoderConfig(norm=norm, dropout=0.0)).eval()
    randomise(net, seed=9)
    x = torch.randn(5, 8, 1)
    with torch.no_grad():
        shift = net.encode(x) - x  # (B, T, 1)
    torch.testing.assert_close(shift, shift[:1, :1].expand_as(shift), rtol=0, atol=1e-5)


def test_inference_plan_follows_weight_changes():
    net = EncoderNet(6, EncoderConfig(**TINY)).eval()
    x = torch.randn(2, 6, 1)
    with torch.no_grad():
        before = net(x).clone()
        net.blocks[0].attn.q.weight.mul_(3.0)  # in-place edit: the cached plan must notice
        net.out.bias.add_(1.0)
        after = net(x)
        ref = net.forward_modules(x)
    torch.testing.assert_close(after, ref)
    assert not torch.allclose(before, after)


# -- mapping and kinaesthetic MLPs -----------------------------------------------------------
@pytest.mark.parametrize("activation", list(Activation))
def test_mapping_mlp_matches_hand_computed(activation):
    net = MappingMLP(MappingConfig(hidden=6, layers=2, activation=activation))
    sd = randomise(net, seed=10)
    x = np.random.default_rng(11).uniform(0, 1, (4, 11))
    act = np.tanh if activation is Activation.TANH else (lambda v: np.maximum(v, 0))
    h = act(x @ sd["hidden.0.weight"].T + sd["hidden.0.bias"])  # 11 -> 6
    h = act(h @ sd["hidden.1.weight"].T + sd["hidden.1.bias"])  # 6 -> 6
    want = h @ sd["out.weight"].T + sd["out.bias"]  # 6 -> 16
    with torch.no_grad():
        got = net(torch.as_tensor(x, dtype=torch.float32)).double().numpy()
    assert got.shape == (4, 16)
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)


def test_kin_mlp_matches_hand_computed():
    net = KinMLP(KinConfig(hidden=(5, 3)))
    sd = randomise(net, seed=12)
    x = np.random.default_rng(13).uniform(0, 1, (4, 16))
    h = np.maximum(x @ sd["hidden.0.weight"].T + sd["hidden.0.bias"], 0)
    h = np.maximum(h @ sd["hidden.1.weight"].T + sd["hidden.1.bias"], 0)
    want = h @ sd["out.weight"].T + sd["out.bias"]
    with torch.no_grad():
        got = net(torch.as_tensor(x, dtype=torch.float32)).double().numpy()
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)


def test_keras_initialisers():
    """Glorot-uniform kernels within ±√(6/(fan_in + fan_out)), zero biases, LN γ = 1, β = 0."""
    net = EncoderNet(10, EncoderConfig(), torch.Generator().manual_seed(0))
    q = net.blocks[0].attn.q
    bound = np.sqrt(6 / (1 + 1024))
    w = q.weight.detach().abs().max().item()
    assert 0.5 * bound < w <= bound
    assert q.bias.detach().abs().max().item() == 0.0
    assert net.blocks[0].norm1.weight.detach().min().item() == 1.0
    assert net.blocks[0].norm1.bias.detach().abs().max().item() == 0.0
