"""The functional DCNN against an independent truth: the same network built from torch.nn layers
(BatchNorm1d in training and eval mode), and a loss computed by hand."""
import math

import pytest
import torch
from torch import nn

from fewshotgait import model
from fewshotgait.model import Labels, LossWeights, ModelConfig

CFG = ModelConfig(window=20, conv_filters=6, kernel_size=5, feature_dim=12, head_hidden=8)


def make(cfg=CFG, seed=0, dtype=torch.float64):
    params = model.init_params(cfg, torch.Generator().manual_seed(seed), dtype=dtype)
    buffers = model.init_buffers(cfg, dtype=dtype)
    return params, buffers


def windows(n, cfg=CFG, seed=1, dtype=torch.float64):
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(n, cfg.channels, cfg.window, generator=g, dtype=dtype) * 2 + 0.5
    y = Labels(
        torch.randint(0, cfg.n_modes, (n,), generator=g),
        torch.randint(0, cfg.n_phases, (n,), generator=g),
        torch.randn(n, generator=g, dtype=dtype) * 10,
    )
    return x, y


class ReferenceDCNN(nn.Module):
    """The architecture from torch.nn layers; its state_dict names are the functional names."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        L = cfg.window - cfg.kernel_size + 1
        h, f, m = cfg.head_hidden, cfg.feature_dim, cfg.n_modes
        self.conv = nn.Conv1d(cfg.channels, cfg.conv_filters, cfg.kernel_size)
        self.bn = nn.BatchNorm1d(cfg.conv_filters, eps=cfg.bn_eps)
        self.features = nn.Linear(cfg.conv_filters * L, f)
        self.mode = nn.Sequential(nn.Linear(f, h), nn.ReLU(), nn.Linear(h, m))
        self.phase = nn.Sequential(nn.Linear(f + m, h), nn.ReLU(), nn.Linear(h, cfg.n_phases))
        self.incline = nn.Sequential(nn.Linear(f + m, h), nn.ReLU(), nn.Linear(h, 1))

    def forward(self, x):
        h = torch.relu(self.features(self.bn(self.conv(x)).flatten(1)))
        mode = self.mode(h)
        hm = torch.cat([h, torch.softmax(mode, -1)], -1)
        return mode, self.phase(hm), self.incline(hm).squeeze(-1)


def reference(params, buffers, cfg=CFG):
    ref = ReferenceDCNN(cfg).double()
    state = dict(params)
    state["bn.running_mean"] = buffers["bn_mean"]
    state["bn.running_var"] = buffers["bn_var"]
    state["bn.num_batches_tracked"] = torch.tensor(0)
    ref.load_state_dict(state, strict=True)  # also checks names and shapes
    return ref


def assert_outputs_close(out, ref_out):
    for a, b in zip(out, ref_out):
        torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-10)


def perturbed(params, rng=2, scale=0.3):
    """Non-trivial BN affine and buffers, so the tests do not pass on identity BN."""
    g = torch.Generator().manual_seed(rng)
    p = dict(params)
    p["bn.weight"] = 1 + scale * torch.randn(p["bn.weight"].shape, generator=g, dtype=torch.float64)
    p["bn.bias"] = scale * torch.randn(p["bn.bias"].shape, generator=g, dtype=torch.float64)
    return p


def test_output_shapes_default_config():
    cfg = ModelConfig()
    params, buffers = make(cfg, dtype=torch.float32)
    out = model.forward(params, buffers, torch.randn(7, 4, 100))
    assert out.mode_logits.shape == (7, 5)
    assert out.phase_logits.shape == (7, 4)
    assert out.incline.shape == (7,)
    assert params["features.weight"].shape == (128, 32 * 96)
    assert all(v.dtype == torch.float32 for v in params.values())


def test_batch_bn_equals_torch_batchnorm_training():
    params, buffers = make()
    params = perturbed(params)
    x, _ = windows(9)
    ref = reference(params, buffers).train()
    with torch.no_grad():
        assert_outputs_close(model.forward(params, buffers, x, "batch"), ref(x))


def test_running_bn_equals_torch_batchnorm_eval():
    params, buffers = make()
    params = perturbed(params)
    g = torch.Generator().manual_seed(5)
    buffers = dict(buffers, bn_mean=torch.randn(6, generator=g, dtype=torch.float64),
                   bn_var=torch.rand(6, generator=g, dtype=torch.float64) + 0.5)
    x, _ = windows(9)
    ref = reference(params, buffers).eval()
    with torch.no_grad():
        assert_outputs_close(model.forward(params, buffers, x, "running"), ref(x))
        assert_outputs_close(model.forward(params, buffers, x), ref(x))  # "running" is the default


def test_input_normalisation_and_given_stats():
    params, buffers = make()
    x, _ = windows(9)
    mean, std = torch.tensor([0.5, -1.0, 2.0, 0.0]), torch.tensor([2.0, 0.5, 1.0, 3.0])
    b = dict(buffers, input_mean=mean.double(), input_std=std.double())
    x_scaled = (x - mean.double()[:, None]) / std.double()[:, None]
    # Normalisation inside the model = feeding pre-normalised windows to an identity-scaled model.
    assert_outputs_close(model.forward(params, b, x, "batch"), model.forward(params, buffers, x_scaled, "batch"))
    # Calibration statistics of x given as a tuple reproduce x's own batch statistics.
    stats = model.bn_batch_stats(params, b, x)
    assert_outputs_close(model.forward(params, b, x, stats), model.forward(params, b, x, "batch"))
    # ... and statistics of another set normalise x like eval-mode BN with those as running stats.
    x_cal, _ = windows(11, seed=7)
    stats = model.bn_batch_stats(params, buffers, x_cal)
    b2 = dict(buffers, bn_mean=stats[0], bn_var=stats[1])
    with torch.no_grad():
        assert_outputs_close(model.forward(params, buffers, x, stats), reference(params, b2).eval()(x))


def test_population_stats_equal_one_big_batch():
    params, buffers = make()
    x, _ = windows(50)
    whole = model.bn_batch_stats(params, buffers, x)
    for chunks in (x.split(7), x, [x]):
        got = model.population_bn_stats(params, buffers, chunks, chunk=13)
        torch.testing.assert_close(got, whole, rtol=1e-12, atol=1e-12)


def test_loss_is_weighted_sum_computed_by_hand():
    params, buffers = make()
    x, y = windows(9)
    out = model.forward(params, buffers, x, "batch")

    def ce(logits, target):  # -log softmax at the target, averaged
        log_z = torch.log(torch.exp(logits).sum(-1))
        return (log_z - logits[torch.arange(len(target)), target]).mean()

    rmse = math.sqrt(((out.incline - y.incline) ** 2).mean().item())
    want = 0.6 * ce(out.phase_logits, y.phase) + 0.2 * rmse + 0.2 * ce(out.mode_logits, y.mode)
    torch.testing.assert_close(model.loss(params, buffers, x, y), want, rtol=1e-12, atol=0)
    w = LossWeights(gait=1.0, incline=0.0, mode=0.0)
    torch.testing.assert_close(model.loss(params, buffers, x, y, w), ce(out.phase_logits, y.phase))


def test_phase_and_incline_heads_see_the_mode_prediction():
    params, buffers = make()
    x, _ = windows(9)
    base = model.forward(params, buffers, x, "batch")
    p = dict(params, **{"mode.2.weight": params["mode.2.weight"] + 0.5})
    p["mode.2.weight"][0] += 1.0  # not a uniform shift: softmax would ignore that
    moved = model.forward(p, buffers, x, "batch")
    assert not torch.allclose(moved.mode_logits, base.mode_logits)
    assert (moved.phase_logits - base.phase_logits).abs().max() > 1e-4
    assert (moved.incline - base.incline).abs().max() > 1e-4
    # The reverse does not hold: the phase head does not feed the mode head.
    p = dict(params, **{"phase.2.weight": params["phase.2.weight"] + 1.0})
    torch.testing.assert_close(model.forward(p, buffers, x, "batch").mode_logits, base.mode_logits)


def test_init_deterministic_and_pytorch_default_like():
    a, _ = make(ModelConfig(), seed=3, dtype=torch.float32)
    b, _ = make(ModelConfig(), seed=3, dtype=torch.float32)
    c, _ = make(ModelConfig(), seed=4, dtype=torch.float32)
    assert list(a) == list(model.param_names(ModelConfig()))
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert not torch.equal(a["features.weight"], c["features.weight"])
    assert list(a)[:4] == list(model.FEATURE_EXTRACTOR_FROZEN)
    fan_in = {"conv": 4 * 5, "features": 32 * 96, "mode.0": 128, "mode.2": 64, "phase.0": 133}
    for layer, n in fan_in.items():
        w = a[f"{layer}.weight"]
        bound = 1 / math.sqrt(n)
        assert w.abs().max() <= bound
        assert a[f"{layer}.bias"].abs().max() <= bound
        if w.numel() > 1000:  # U(-b, b) has std b / sqrt(3)
            assert abs(w.std().item() - bound / math.sqrt(3)) < 0.05 * bound
    assert torch.equal(a["bn.weight"], torch.ones(32)) and torch.equal(a["bn.bias"], torch.zeros(32))


@pytest.mark.parametrize("batched_params", [False, True])
def test_vmap_over_tasks_equals_loop(batched_params):
    params, buffers = make()
    xs = torch.stack([windows(6, seed=s)[0] for s in range(3)])
    if batched_params:
        ps = [perturbed(make(seed=s)[0], rng=s) for s in range(3)]
        stacked = {k: torch.stack([p[k] for p in ps]) for k in params}
        got = torch.func.vmap(model.forward, in_dims=(0, None, 0, None))(stacked, buffers, xs, "batch")
    else:
        ps = [params] * 3
        got = torch.func.vmap(model.forward, in_dims=(None, None, 0, None))(params, buffers, xs, "batch")
    for i in range(3):  # batch statistics are per task under vmap
        assert_outputs_close([o[i] for o in got], model.forward(ps[i], buffers, xs[i], "batch"))
