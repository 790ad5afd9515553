"""``detect.doh_net``: checkpoint layout, the whole detector with planted weights, batching.

The public checkpoint's key list is written out here from the public architecture's rules
(``lib/model/faster_rcnn/resnet.py``: ResNet-101 ``[3, 4, 23, 3]`` bottlenecks of widths 64,
128, 256, 512 x 4, a projection shortcut in each stage's first block; ``rpn.py``;
``extension_layers.py``), not from ``HandObjectNet.state_dict()``. The planted-weights test
cannot show that real footage is detected well (no public weights are used); it pins the
data flow and the demo's post-processing to numbers worked out by hand.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from hrp_pipeline.detect.doh_net import (
    CheckpointError,
    DohRunner,
    HandObjectNet,
    RunnerConfig,
    checkpoint_sha256,
    image_blob,
    image_scale,
    load_checkpoint,
)
from hrp_pipeline.detect.doh_net.checkpoint import check_state_dict
from hrp_pipeline.detect.doh_net.heads import enlarge_rois


@pytest.fixture(autouse=True)
def _flush_denormal():
    """Random ResNet-101 activations decay into denormals, which are ~20x slower on CPU."""
    torch.set_flush_denormal(True)
    yield
    torch.set_flush_denormal(False)


def public_shapes() -> dict[str, tuple[int, ...]]:
    """Every key of the public model's state dict with its shape."""
    shapes: dict[str, tuple[int, ...]] = {}

    def conv(prefix, cin, cout, k, bias=False):
        shapes[f"{prefix}.weight"] = (cout, cin, k, k)
        if bias:
            shapes[f"{prefix}.bias"] = (cout,)

    def bn(prefix, c):
        for name in ("weight", "bias", "running_mean", "running_var"):
            shapes[f"{prefix}.{name}"] = (c,)
        shapes[f"{prefix}.num_batches_tracked"] = ()

    def linear(prefix, cin, cout):
        shapes[f"{prefix}.weight"] = (cout, cin)
        shapes[f"{prefix}.bias"] = (cout,)

    conv("RCNN_base.0", 3, 64, 7)
    bn("RCNN_base.1", 64)
    inplanes = 64
    stages = zip(("RCNN_base.4", "RCNN_base.5", "RCNN_base.6", "RCNN_top.0"), (64, 128, 256, 512), (3, 4, 23, 3))
    for prefix, planes, blocks in stages:
        for i in range(blocks):
            p = f"{prefix}.{i}"
            conv(f"{p}.conv1", inplanes, planes, 1)
            bn(f"{p}.bn1", planes)
            conv(f"{p}.conv2", planes, planes, 3)
            bn(f"{p}.bn2", planes)
            conv(f"{p}.conv3", planes, 4 * planes, 1)
            bn(f"{p}.bn3", 4 * planes)
            if i == 0:
                conv(f"{p}.downsample.0", inplanes, 4 * planes, 1)
                bn(f"{p}.downsample.1", 4 * planes)
            inplanes = 4 * planes
    conv("RCNN_rpn.RPN_Conv", 1024, 512, 3, bias=True)
    conv("RCNN_rpn.RPN_cls_score", 512, 24, 1, bias=True)
    conv("RCNN_rpn.RPN_bbox_pred", 512, 48, 1, bias=True)
    linear("RCNN_cls_score", 2048, 3)
    linear("RCNN_bbox_pred", 2048, 12)
    linear("extension_layer.hand_contact_state_layer.0", 2048, 32)
    linear("extension_layer.hand_contact_state_layer.3", 32, 5)
    linear("extension_layer.hand_dydx_layer", 2048, 3)
    linear("extension_layer.hand_lr_layer", 2048, 1)
    return shapes


def random_public_state() -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(0)
    state = {}
    for k, shape in public_shapes().items():
        if k.endswith("num_batches_tracked"):
            state[k] = torch.tensor(1234, dtype=torch.long)
        elif k.endswith("running_var"):
            state[k] = torch.rand(shape, generator=g) + 0.5
        else:
            state[k] = torch.randn(shape, generator=g) * 0.01
    return state


@pytest.fixture(scope="module")
def public_state() -> dict[str, torch.Tensor]:
    return random_public_state()


@pytest.fixture(scope="module")
def public_file(tmp_path_factory, public_state):
    state = public_state
    path = tmp_path_factory.mktemp("doh") / "faster_rcnn_1_8_132028.pth"
    torch.save({"model": state, "pooling_mode": "align", "epoch": 8, "session": 1}, path)
    return path, state


def test_checkpoint_in_public_layout_loads_every_tensor_exactly(public_file) -> None:
    path, state = public_file
    net = load_checkpoint(path)
    assert net.pooling_mode == "align"
    got = net.state_dict()
    assert set(got) == set(state)
    assert len(state) == 642
    for k, v in state.items():
        assert torch.equal(got[k], v), k
    assert len(checkpoint_sha256(path)) == 64


def test_checkpoint_without_num_batches_tracked_and_pool_mode(tmp_path, public_state) -> None:
    state = {k: v for k, v in public_state.items() if not k.endswith("num_batches_tracked")}
    path = tmp_path / "old.pth"
    torch.save({"model": state, "pooling_mode": "pool"}, path)
    net = load_checkpoint(path)
    assert net.pooling_mode == "pool"
    assert torch.equal(net.state_dict()["RCNN_top.0.2.bn3.running_var"], state["RCNN_top.0.2.bn3.running_var"])


def test_bad_keys_are_named(public_state) -> None:
    expected = HandObjectNet().state_dict()
    state = public_state
    renamed = dict(state)
    renamed["RCNN_cls_score.weights"] = renamed.pop("RCNN_cls_score.weight")
    with pytest.raises(CheckpointError, match=r"missing keys 1: RCNN_cls_score\.weight;.*unexpected keys 1: RCNN_cls_score\.weights"):
        check_state_dict(renamed, expected)
    missing = {k: v for k, v in state.items() if k != "extension_layer.hand_lr_layer.bias"}
    with pytest.raises(CheckpointError, match=r"missing keys 1: extension_layer\.hand_lr_layer\.bias$"):
        check_state_dict(missing, expected)
    extra = dict(state, **{"RCNN_extra.weight": torch.zeros(1)})
    with pytest.raises(CheckpointError, match=r"^checkpoint .*: unexpected keys 1: RCNN_extra\.weight$"):
        check_state_dict(extra, expected)
    wrong = dict(state, **{"RCNN_bbox_pred.weight": torch.zeros(4, 2048)})
    with pytest.raises(CheckpointError, match=r"shape mismatches 1: RCNN_bbox_pred\.weight \(4, 2048\) != \(12, 2048\)"):
        check_state_dict(wrong, expected)
    many = {k: v for k, v in state.items() if not k.startswith("RCNN_top")}
    with pytest.raises(CheckpointError, match=r"missing keys 50: RCNN_top\.0\.0\.bn1\.bias, .*\(45 more\)"):
        check_state_dict(many, expected)


def test_load_errors(tmp_path, public_file) -> None:
    with pytest.raises(FileNotFoundError, match=r"ddshan/hand_object_detector.*detect\.doh\.checkpoint"):
        load_checkpoint(tmp_path / "nope.pth")
    _, state = public_file
    renamed = dict(state)
    renamed["RCNN_rpn.RPN_conv.weight"] = renamed.pop("RCNN_rpn.RPN_Conv.weight")
    path = tmp_path / "renamed.pth"
    torch.save({"model": renamed, "pooling_mode": "align"}, path)
    with pytest.raises(CheckpointError, match=r"renamed\.pth: .*missing keys 1: RCNN_rpn\.RPN_Conv\.weight.*RPN_conv"):
        load_checkpoint(path)
    path = tmp_path / "pickled.pth"
    torch.save({"model": {}, "pooling_mode": "align", "cfg": _Opaque()}, path)
    with pytest.raises(CheckpointError, match="weights_only=True"):
        load_checkpoint(path)
    path = tmp_path / "crop.pth"
    torch.save({"model": {}, "pooling_mode": "crop"}, path)
    with pytest.raises(CheckpointError, match="pooling_mode"):
        load_checkpoint(path)


class _Opaque:
    """An object ``torch.load(weights_only=True)`` refuses."""


# --- the whole detector with planted weights --------------------------------------------------


def planted_net(pooling_mode: str) -> HandObjectNet:
    """Backbone and RoI tower zero (features exactly 0), heads set through their biases; 4
    post-NMS RoIs instead of 300 keep the test fast (the other 3 are zero rows either way)."""
    net = HandObjectNet(pooling_mode, post_nms_top_n=4)
    with torch.no_grad():
        for t in net.state_dict().values():
            t.zero_()
        for name, buf in net.named_buffers():
            if name.endswith("running_var"):
                buf.fill_(1.0)
        net.RCNN_rpn.RPN_cls_score.bias[12:] = torch.arange(12.0) / 10  # fg logits; bg 0
        net.RCNN_cls_score.bias[:] = torch.log(torch.tensor([2.0, 3.0, 5.0]))  # p = .2, .3, .5
        net.RCNN_bbox_pred.bias[8] = 5.0  # hand dx = 5 * 0.1 std
        ext = net.extension_layer
        ext.hand_contact_state_layer[0].bias[:2] = torch.tensor([1.0, -1.0])
        ext.hand_contact_state_layer[3].weight[4, 0] = 2.0
        ext.hand_contact_state_layer[3].bias[3] = 1.0  # logits [0, 0, 0, 1, 2]
        ext.hand_dydx_layer.bias[:] = torch.tensor([0.3, 3.0, 4.0])
        ext.hand_lr_layer.bias[0] = 0.7
    return net


@pytest.mark.parametrize("pooling_mode", ["align", "pool"])
def test_planted_detector_worked_out_by_hand(pooling_mode: str) -> None:
    """A 32 x 64 frame at scale 16 is a 16 x 32 blob (factor 0.5) and a 1 x 2 feature map. All
    24 anchors clip to [0, 0, 31, 15], so NMS 0.7 keeps one RoI and the others are zero rows. Every RoI has features 0: class probabilities (.2, .3, .5); the hand box moves by
    dx 0.5 of the RoI width. Real RoI: hand [16, 0, 48, 16] clips to [16, 0, 31, 15], / 0.5 ->
    [32, 0, 62, 30]; object (zero deltas) [0, 0, 32, 16] -> [0, 0, 62, 30]. Zero row (w = h = 1,
    centre 0.5): hand [0.5, 0, 1.5, 1] -> [1, 0, 3, 2]; object [0, 0, 1, 1] -> [0, 0, 2, 2].
    Per class NMS 0.3 keeps the real row and one zero row (IoU 0 and 9 / 1953). Contact
    argmax of [0, 0, 0, 1, 2] = 4; offset [0.3, 0.1 * 3/5, 0.1 * 4/5]; side sigmoid(0.7) > .5."""
    runner = DohRunner(planted_net(pooling_mode), RunnerConfig(device="cpu", scale=16, score_threshold=0.25))
    frames = np.random.default_rng(0).integers(0, 256, (2, 32, 64, 3), dtype=np.uint8)
    extras = [4.0, 0.3, 0.06, 0.08, 1.0]
    hand = np.array([[32, 0, 62, 30, 0.5, *extras], [1, 0, 3, 2, 0.5, *extras]], dtype=np.float32)
    obj = np.array([[0, 0, 62, 30, 0.3, *extras], [0, 0, 2, 2, 0.3, *extras]], dtype=np.float32)
    for hand_dets, obj_dets in runner.detect(frames):
        assert hand_dets.dtype == np.float32 and obj_dets.dtype == np.float32
        np.testing.assert_allclose(hand_dets, hand, rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(obj_dets, obj, rtol=1e-6, atol=1e-6)
    # objects (0.3) fail a 0.4 threshold: an empty (0, 10) array, hands unchanged
    runner = DohRunner(runner.net, RunnerConfig(device="cpu", scale=16, score_threshold=0.4))
    ((hand_dets, obj_dets),) = runner.detect(frames[:1])
    assert obj_dets.shape == (0, 10) and obj_dets.dtype == np.float32
    np.testing.assert_allclose(hand_dets, hand, rtol=1e-6, atol=1e-6)


def test_enlarge_rois_swaps_the_caps() -> None:
    rois = torch.tensor([[[0.0, 10, 20, 50, 40]]])  # w 40, h 20
    info = torch.tensor([[45.0, 100.0, 1.0]])  # blob H 45, W 100
    # x1 10 - 12 -> 0; y1 20 - 6 = 14; x2 50 + 12 = 62 capped by H = 45; y2 40 + 6 = 46 (W = 100)
    torch.testing.assert_close(enlarge_rois(rois, info), torch.tensor([[[0.0, 0, 14, 45, 46]]]))


def test_contact_and_offset_read_padded_features_side_unpadded() -> None:
    torch.manual_seed(0)
    net = HandObjectNet(post_nms_top_n=6)
    base = torch.rand(1, 1024, 3, 5)
    info = torch.tensor([[48.0, 80.0, 1.0]])
    with torch.inference_mode():
        out = net.forward_features(base, info)
        feat = net.head_to_tail(net.pool(base, out.rois.view(-1, 5)))
        padded = net.head_to_tail(net.pool(base, enlarge_rois(out.rois, info).view(-1, 5)))
        ext = net.extension_layer
        torch.testing.assert_close(out.contact[0], ext.hand_contact_state_layer(padded))
        torch.testing.assert_close(out.offset[0, :, 0], ext.hand_dydx_layer(padded)[:, 0])
        torch.testing.assert_close(out.side[0], ext.hand_lr_layer(feat))
        torch.testing.assert_close(out.cls_prob[0], torch.softmax(net.RCNN_cls_score(feat), 1))
        assert not torch.allclose(ext.hand_lr_layer(padded), out.side[0], atol=1e-6)  # the test can tell
        norms = out.offset[0, :, 1:].norm(dim=1)
        torch.testing.assert_close(norms, torch.full_like(norms, 0.1))


# --- preprocessing and batching ---------------------------------------------------------------


def test_image_scale_and_blob_as_the_demo() -> None:
    assert image_scale(480, 640) == 1.25  # 600 / 480; 800 <= 1000
    assert image_scale(1080, 1920) == 1000 / 1920  # np.round(0.556 * 1920) = 1067 > 1000
    assert image_scale(600, 1000) == 1.0
    frame = np.zeros((4, 6, 3), dtype=np.uint8)
    frame[..., 0], frame[..., 1], frame[..., 2] = 10, 20, 30  # RGB
    blob, factor = image_blob(frame, scale=4, max_size=1000)
    assert factor == 1.0 and blob.shape == (4, 6, 3) and blob.dtype == np.float32
    np.testing.assert_array_equal(blob[0, 0], np.float32([30 - 102.9801, 20 - 115.9465, 10 - 122.7717]))
    blob, factor = image_blob(frame, scale=8, max_size=1000)
    assert factor == 2.0 and blob.shape == (8, 12, 3)


def test_runner_config_validation() -> None:
    with pytest.raises(ValueError, match="autocast"):
        RunnerConfig(autocast="int8")
    with pytest.raises(ValueError, match="fp16"):
        DohRunner(HandObjectNet(post_nms_top_n=1), RunnerConfig(device="cpu", autocast="fp16"))


def textured_frames(n: int, h: int, w: int) -> np.ndarray:
    """Smooth colour gradients with noise and a bright blob, different per frame."""
    rng = np.random.default_rng(7)
    yy, xx = np.mgrid[0:h, 0:w]
    out = []
    for i in range(n):
        base = np.stack([xx * 255 / w, yy * 255 / h, (xx + yy + 40 * i) % 255], -1)
        blob = 120 * np.exp(-((xx - w * (0.3 + 0.2 * i)) ** 2 + (yy - h / 2) ** 2) / (2 * (h / 5) ** 2))
        out.append(np.clip(base * 0.7 + blob[..., None] + rng.normal(0, 12, (h, w, 3)), 0, 255))
    return np.stack(out).astype(np.uint8)


def _assert_same_dets(a, b) -> None:
    for (h1, o1), (h2, o2) in zip(a, b, strict=True):
        for x, y in ((h1, h2), (o1, o2)):
            assert x.shape == y.shape
            np.testing.assert_allclose(x[:, :4], y[:, :4], atol=5e-3)  # pixels
            np.testing.assert_allclose(x[:, 4], y[:, 4], atol=1e-4)
            np.testing.assert_array_equal(x[:, [5, 9]], y[:, [5, 9]])
            np.testing.assert_allclose(x[:, 6:9], y[:, 6:9], atol=1e-4)


@pytest.fixture(scope="module")
def random_net() -> HandObjectNet:
    torch.manual_seed(1)
    net = HandObjectNet(post_nms_top_n=12)
    with torch.no_grad():  # class scores spread enough that thresholds 0.0 and 0.34 differ
        net.RCNN_cls_score.weight.mul_(30.0)
    return net


def test_batched_equals_batch_one(random_net) -> None:
    torch.set_flush_denormal(True)
    frames = textured_frames(3, 64, 96)
    cfg = {"device": "cpu", "scale": 64, "score_threshold": 0.0}
    one = DohRunner(random_net, RunnerConfig(batch_size=1, **cfg)).detect(frames)
    three = DohRunner(random_net, RunnerConfig(batch_size=3, **cfg)).detect(frames)
    two = DohRunner(random_net, RunnerConfig(batch_size=2, **cfg)).detect(frames)  # 2 + 1
    assert sum(len(h) + len(o) for h, o in one) > 6
    _assert_same_dets(one, three)
    _assert_same_dets(one, two)


def test_low_threshold_run_can_be_thresholded_later(random_net) -> None:
    frames = textured_frames(2, 64, 96)
    low = DohRunner(random_net, RunnerConfig(device="cpu", scale=64, batch_size=2, score_threshold=0.0))
    high = DohRunner(random_net, RunnerConfig(device="cpu", scale=64, batch_size=2, score_threshold=0.34))
    low_dets = low.detect(frames)
    later = [(h[h[:, 4] > 0.34], o[o[:, 4] > 0.34]) for h, o in low_dets]
    direct = high.detect(frames)
    assert any(len(h) < len(hl) for (h, _), (hl, _) in zip(direct, low_dets))
    _assert_same_dets(later, direct)
    assert math.isclose(sum(len(h) for h, _ in direct), sum(len(h) for h, _ in later))
