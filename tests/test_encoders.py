"""The encoders on tiny params: networks, training, encoder files, the tdc and vae stages, bad input."""

import os

import numpy as np
import pytest
import torch
from safetensors import safe_open
from safetensors.torch import load_file, save_file

from stages.demos import run_demos
from stages.encoders import EncoderFileError, embed, load_encoder, save_encoder
from stages.encoders.kinds import build_network
from stages.encoders.networks import VOCAB, CellEmbedding, Conv3x3, NetConfig, vae_loss
from stages.encoders.train import cpu_threads, learning_rate, resolve_runtime
from stages.pairs import run_pairs
from stages.params import DatasetParams, DemosParams, PairsParams, SplitSizes, TdcParams, VaeParams
from stages.records import read_frames
from stages.tdc import run_tdc
from stages.vae import kl_weight, run_vae

torch.set_num_threads(1)  # tiny networks: threads only contend on a shared machine

PAIRS = PairsParams(sizes=SplitSizes(train=1200, val=300, test=300), shard_rows=1000, seed=1)
TDC = TdcParams(epochs=2, batch_size=32, channels=8, embedding_dim=16, eval_batch_size=256, threads=1)
VAE = VaeParams(epochs=2, batch_size=32, channels=8, latent_dim=4, eval_batch_size=256, threads=1)
DATASETS = {
    8: DatasetParams(grid_size=8, mazes=24, min_rooms=1, max_rooms=2, seed=11),
    16: DatasetParams(grid_size=16, mazes=10, min_rooms=3, max_rooms=6, seed=12),
}


@pytest.fixture(scope="module")
def videos(tmp_path_factory):
    """Per grid size: the real demos and pairs stages on tiny params."""
    root = tmp_path_factory.mktemp("enc")
    made = {}
    for w, ds in DATASETS.items():
        run_demos(ds, DemosParams(image_mazes=0), root / f"demos{w}", root / f"demos{w}.json")
        frames = root / f"demos{w}" / "frames.parquet"
        run_pairs(ds, PAIRS, frames, root / f"pairs{w}", root / f"pairs{w}.json")
        made[w] = (ds, frames, root / f"pairs{w}", root / f"pairs{w}.json")
    return made


def tdc(videos, tmp_path, w=8, params=TDC, **kw):
    ds, frames, pairs, report = videos[w]
    out = tmp_path / "enc" / "tdc.safetensors"
    m = run_tdc(ds, PAIRS.buckets, params, frames, pairs, out, tmp_path / "rep" / "tdc", report, **kw)
    return m, out


def random_obs(n, w, seed=0):
    rng = np.random.default_rng(seed)
    return np.stack([rng.integers(0, v, (n, w, w)) for v in VOCAB], -1).astype(np.uint8)


# ---------------------------------------------------------------- networks


@pytest.mark.parametrize("w", [8, 16])
@pytest.mark.parametrize("down", ["maxpool", "stride"])
def test_shapes(w, down):
    obs = torch.from_numpy(random_obs(5, w))
    t = build_network(NetConfig("tdc", w, channels=8, embedding_dim=16, downsample=down, classes=5))
    assert t.embed(obs).shape == (5, 16) and t(obs, obs).shape == (5, 5)
    v = build_network(NetConfig("vae", w, channels=8, embedding_dim=4, downsample=down))
    logits, mean, log_var = v(obs)
    assert mean.shape == log_var.shape == (5, 4) and v.embed(obs).shape == (5, 4)
    assert [lg.shape for lg in logits] == [(5, k, w, w) for k in VOCAB]
    # The paper's defaults: 24 embedding channels into the first conv, a 256-d embedding.
    paper = build_network(NetConfig("tdc", w))
    assert paper.phi.convs[0][0].in_channels == 24 and paper.embed(obs).shape == (5, 256)
    assert sum(isinstance(m, torch.nn.BatchNorm2d) for m in paper.phi.modules()) == 3 + 2 * 3


def test_fast_embedding_equals_lookup():
    slow, fast = CellEmbedding(fast=False), CellEmbedding(fast=True)
    fast.load_state_dict(slow.state_dict())
    obs = torch.from_numpy(random_obs(7, 8))
    assert torch.equal(slow(obs), fast(obs))
    # and the gradients reach the same table rows
    slow(obs).square().sum().backward()
    fast(obs).square().sum().backward()
    for a, b in zip(slow.parameters(), fast.parameters()):
        assert torch.allclose(a.grad, b.grad, atol=1e-5)


@pytest.mark.parametrize("kind, downsample", [("tdc", "maxpool"), ("tdc", "stride"), ("vae", "maxpool")])
def test_fast_network_equals_plain(kind, downsample):
    """The fast runtime's kernels (folded embedding + first conv, dense convs, max-pool before
    ReLU) compute the plain network's function and gradients from the same weights."""
    cfg = NetConfig(kind, 8, channels=8, embedding_dim=4, downsample=downsample)
    torch.manual_seed(0)
    plain = build_network(cfg, fast=False)
    fast = build_network(cfg, fast=True)
    fast.load_state_dict(plain.state_dict())
    obs = torch.from_numpy(random_obs(6, 8))
    y1, y2 = plain.embed(obs), fast.embed(obs)
    assert torch.allclose(y1, y2, atol=1e-5)
    (y1 * y1.detach()).sum().backward()
    (y2 * y1.detach()).sum().backward()
    for (name, a), b in zip(plain.named_parameters(), fast.parameters()):
        if a.grad is not None:
            assert torch.allclose(a.grad, b.grad, atol=1e-4), name


@pytest.mark.parametrize("h, stride", [(2, 1), (4, 1), (4, 2), (8, 1)])
def test_dense_conv_equals_conv(h, stride):
    torch.manual_seed(0)
    plain, dense = Conv3x3(6, 5, stride), Conv3x3(6, 5, stride, dense=True)
    dense.load_state_dict(plain.state_dict())
    x = torch.randn(3, 6, h, h).to(memory_format=torch.channels_last)
    x1, x2 = x.clone().requires_grad_(), x.clone().requires_grad_()
    y1, y2 = plain(x1), dense(x2)
    assert y1.shape == y2.shape and torch.allclose(y1, y2, atol=1e-5)
    (y1 * y1.detach()).sum().backward()
    (y2 * y1.detach()).sum().backward()
    assert torch.allclose(x1.grad, x2.grad, atol=1e-5)
    assert torch.allclose(plain.weight.grad, dense.weight.grad, atol=1e-4)


def test_few_steps_lower_the_loss():
    torch.manual_seed(0)
    obs = torch.from_numpy(random_obs(8, 8)).repeat(8, 1, 1, 1)  # 8 distinct frames: learnable in a few steps
    y = torch.arange(64) % 8 % 5  # a function of the pair
    net = build_network(NetConfig("tdc", 8, channels=8, embedding_dim=16))
    opt = torch.optim.Adam(net.parameters(), 1e-3)
    losses = []
    for _ in range(30):
        loss = torch.nn.functional.cross_entropy(net(obs, obs.flip(0)), y)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < 0.7 * losses[0]
    # Frames like the mazes': mostly empty floor (object 1), a few random cells.
    sparse = torch.ones_like(obs) * torch.tensor([1, 0, 0], dtype=torch.uint8)
    mask = torch.rand(obs.shape[:3]) < 0.1
    sparse[mask] = obs[mask]
    obs = sparse
    vae = build_network(NetConfig("vae", 8, channels=8, embedding_dim=4))
    opt = torch.optim.Adam(vae.parameters(), 1e-2)
    first = None
    for _ in range(30):
        logits, mean, log_var = vae(obs)
        loss, _, _ = vae_loss(logits, obs, mean, log_var)
        opt.zero_grad()
        loss.backward()
        opt.step()
        first = first or loss.item()
    assert loss.item() < 0.8 * first


# ---------------------------------------------------------------- stages


def test_tdc_stage(videos, tmp_path):
    m, out = tdc(videos, tmp_path, progress=False)
    rep = tmp_path / "rep" / "tdc"
    assert {p.name for p in rep.iterdir()} == {"metrics.json", "curves.tsv", "confusion.png"}
    t = m["test"]
    assert t["pairs"] == PAIRS.sizes.test and 0 < t["cross_maze_pairs"] < t["pairs"]
    # The figures agree: overall accuracy is the pair-weighted mean of within- and cross-maze accuracy.
    cross = t["cross_maze_pairs"] / t["pairs"]
    assert t["accuracy"] == pytest.approx((1 - cross) * t["within_maze"] + cross * t["cross_maze"], abs=2e-4)
    assert set(m["test"]["per_bucket"]) == {"0", "1", "2", "3-4", "5-10"}
    matrix = np.array(t["confusion"])  # the figure's data: rows true, columns predicted
    assert matrix.sum() == t["pairs"] and np.trace(matrix) / t["pairs"] == pytest.approx(t["accuracy"], abs=1e-4)
    diagonal = np.diag(matrix) / matrix.sum(1)
    assert diagonal == pytest.approx([t["per_bucket"][k] for k in ("0", "1", "2", "3-4", "5-10")], abs=1e-4)
    assert m["oracle_test"]["all"] is not None and m["epochs_run"] == 2
    assert len((rep / "curves.tsv").read_text().splitlines()) == 1 + 2
    assert not out.with_name(".tdc.resume").exists()  # removed once the run completes
    # Embeddings of the saved file: shape, eval-mode determinism, independent of the batching.
    frames = read_frames(videos[8][1]).obs
    enc = load_encoder(out)
    z = embed(enc, frames)
    assert z.shape == (len(frames), 16) and z.dtype == np.float32
    assert np.array_equal(z, embed(out, frames)) and np.array_equal(z, enc(frames))
    assert np.allclose(z, embed(enc, frames, batch_size=7), atol=1e-5)


def test_save_load_identical_embeddings(tmp_path):
    obs = random_obs(50, 16)
    for cfg in (NetConfig("tdc", 16, channels=8, embedding_dim=16), NetConfig("vae", 16, channels=8, embedding_dim=4)):
        torch.manual_seed(0)
        net = build_network(cfg)
        net.train()
        net(*(torch.from_numpy(obs),) * (2 if cfg.kind == "tdc" else 1))  # move the BN running stats
        net.eval()
        with torch.no_grad():
            direct = net.embed(torch.from_numpy(obs)).numpy()
        save_encoder(tmp_path / f"{cfg.kind}.pt", net, cfg, {"note": "test"})
        torch.manual_seed(1)
        enc = load_encoder(tmp_path / f"{cfg.kind}.pt")
        loaded_after = torch.rand(3)
        torch.manual_seed(1)
        assert torch.equal(loaded_after, torch.rand(3))  # loading leaves the random stream where it was
        assert enc.config == cfg and enc.info == {"note": "test"}
        # The loaded network convolves with oneDNN's direct kernel, its batch norms folded into the
        # convolutions (`files.for_inference`): the same function, up to float rounding.
        assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in enc.network.modules())
        assert np.allclose(embed(enc, obs), direct, atol=1e-5)


def test_same_seed_same_weights_and_resume(videos, tmp_path):
    _, a = tdc(videos, tmp_path / "a")
    _, b = tdc(videos, tmp_path / "b")
    _, c = tdc(videos, tmp_path / "c", params=TDC.model_copy(update=dict(seed=1)))
    sa, sb, sc = (load_file(p) for p in (a, b, c))
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
    assert not all(torch.equal(sa[k], sc[k]) for k in sa)

    # Interrupted after epoch 1 (the checkpoint is on disk), then rerun: it resumes at epoch 2
    # and ends with the same weights as the uninterrupted run.
    def stop(epoch, row):
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        tdc(videos, tmp_path / "d", on_epoch_end=stop)
    ckpt = tmp_path / "d" / "enc" / ".tdc.resume"
    assert ckpt.exists() and not (tmp_path / "d" / "enc" / "tdc.safetensors").exists()
    seen = []
    tdc(videos, tmp_path / "d", on_epoch_end=lambda e, row: seen.append(e))
    assert seen == [2]
    sd = load_file(tmp_path / "d" / "enc" / "tdc.safetensors")
    assert all(torch.equal(sa[k], sd[k]) for k in sa)


def test_augmented_tdc_is_reproducible_and_says_so(videos, tmp_path):
    aug = TDC.model_copy(update=dict(augment="dihedral"))
    m, a = tdc(videos, tmp_path / "a", params=aug)
    _, b = tdc(videos, tmp_path / "b", params=aug)
    _, plain = tdc(videos, tmp_path / "c")
    sa, sb, sp = (load_file(p) for p in (a, b, plain))
    assert all(torch.equal(sa[k], sb[k]) for k in sa)  # the transforms flow from the seed
    assert not all(torch.equal(sa[k], sp[k]) for k in sa)  # and are applied
    assert any("dihedral" in d for d in m["differences_from_paper_recipe"])


def test_vae_stage(videos, tmp_path):
    ds, frames, pairs, _ = videos[16]
    out = tmp_path / "vae.pt"
    m = run_vae(ds, VAE, frames, pairs, out, tmp_path / "rep")
    assert {p.name for p in (tmp_path / "rep").iterdir()} == {"metrics.json", "curves.tsv", "reconstructions.png"}
    t = m["test"]
    assert t["neg_elbo"] == pytest.approx(t["reconstruction_loss"] + t["kl"], abs=2e-4)  # −ELBO = recon. + KL
    curves = (tmp_path / "rep" / "curves.tsv").read_text().splitlines()
    assert curves[0].split("\t") == ["epoch", "train_loss", "train_acc", "val_loss", "val_acc"]
    z = embed(out, read_frames(frames).obs)
    assert z.shape[1] == 4 and np.isfinite(z).all()


def test_a_few_epochs_teach_both_encoders(videos, tmp_path):
    """The stages learn, not merely run: on a separable toy set (identical frames against frames 5-10
    steps apart, all splits from one video) two TDC epochs score well above chance (0.5), and eight
    VAE epochs at a high rate reconstruct the cells that an untrained decoder gets wrong (its loss
    per cell and channel is ~1.9 nats, its cell accuracy ~0)."""
    ds, frames, _, _ = videos[8]
    toy = PAIRS.model_copy(update=dict(buckets=[[0], [5, 10]], split="video"))
    run_pairs(ds, toy, frames, tmp_path / "toy", tmp_path / "toy.json")
    out = tmp_path / "tdc.safetensors"
    tdc_params = TDC.model_copy(update=dict(lr=1e-3, schedule="onecycle"))
    t = run_tdc(ds, toy.buckets, tdc_params, frames, tmp_path / "toy", out, tmp_path / "tdc", tmp_path / "toy.json")
    assert t["test"]["accuracy"] > 0.7 and t["test"]["loss"] < 0.6, t["test"]
    vae_params = VAE.model_copy(update=dict(epochs=8, lr=1e-2, kl_warmup_epochs=0))
    v = run_vae(ds, vae_params, frames, videos[8][2], tmp_path / "vae.safetensors", tmp_path / "vae")
    assert v["test"]["cell_accuracy"] > 0.8 and v["test"]["reconstruction_loss_per_cell_channel"] < 0.6, v["test"]


def test_an_encoder_file_is_the_same_bytes_in_any_process(tmp_path):
    """Same weights → same file, so DVC sees an unchanged output when a retrain reproduces them."""
    import subprocess
    import sys

    code = (
        "import sys, torch; from stages.encoders import save_encoder;"
        "from stages.encoders.kinds import build_network; from stages.encoders.networks import NetConfig;"
        "cfg = NetConfig('tdc', 8, channels=4, embedding_dim=8); torch.manual_seed(0);"
        "save_encoder(sys.argv[1], build_network(cfg), cfg, {'note': 'x'})"
    )
    for name in ("a.safetensors", "b.safetensors"):
        subprocess.run([sys.executable, "-c", code, str(tmp_path / name)], check=True, cwd=os.getcwd())
    cfg = NetConfig("tdc", 8, channels=4, embedding_dim=8)
    torch.manual_seed(0)
    save_encoder(tmp_path / "c.safetensors", build_network(cfg), cfg, {"note": "x"})
    a, b, c = ((tmp_path / f"{k}.safetensors").read_bytes() for k in "abc")
    assert a == b == c


def test_learning_rate_schedules():
    const = TDC.model_copy(update=dict(lr=3e-4))
    assert {learning_rate(const, s, 100) for s in range(100)} == {3e-4}
    one = TDC.model_copy(update=dict(lr=1e-3, schedule="onecycle", warmup=0.2))
    rates = [learning_rate(one, s, 1000) for s in range(1000)]
    assert rates[0] == pytest.approx(1e-3 / 25) and rates[200] == pytest.approx(1e-3) and max(rates) <= 1e-3
    assert all(a < b for a, b in zip(rates[:200], rates[1:201]))  # warm-up: rising
    assert all(a > b for a, b in zip(rates[200:-1], rates[201:]))  # then decaying
    assert learning_rate(one, 1000, 1000) == pytest.approx(1e-3 / 1e4)


def test_kl_warmup():
    assert [kl_weight(e, 3) for e in range(1, 7)] == [0.25, 0.5, 0.75, 1.0, 1.0, 1.0]
    assert kl_weight(1, 0) == 1.0  # no warm-up: the plain ELBO from the start


def test_vae_resume_matches(videos, tmp_path):
    ds, frames, pairs, _ = videos[8]
    params = VAE.model_copy(update=dict(epoch_size=200))
    run_vae(ds, params, frames, pairs, tmp_path / "a.pt", tmp_path / "ra")

    def stop(epoch, row):
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_vae(ds, params, frames, pairs, tmp_path / "b.pt", tmp_path / "rb", on_epoch_end=stop)
    run_vae(ds, params, frames, pairs, tmp_path / "b.pt", tmp_path / "rb")
    assert (tmp_path / "a.pt").read_bytes() == (tmp_path / "b.pt").read_bytes()  # same weights, same bytes


# ---------------------------------------------------------------- bad input


def test_encoder_for_another_grid_size(videos, tmp_path):
    _, out = tdc(videos, tmp_path, params=TDC.model_copy(update=dict(epochs=1)))
    with pytest.raises(EncoderFileError, match=rf"{out}: encoder for 8x8 grids.*\(3, 16, 16, 3\)"):
        embed(out, random_obs(3, 16))
    bad = random_obs(2, 8)
    bad[0, 0, 0, 2] = 7
    with pytest.raises(EncoderFileError, match="state channel value 7"):
        embed(out, bad)


def test_corrupt_or_truncated_encoder_file(videos, tmp_path):
    _, out = tdc(videos, tmp_path, params=TDC.model_copy(update=dict(epochs=1)))
    data = out.read_bytes()
    truncated, garbage, other = tmp_path / "truncated.pt", tmp_path / "garbage.pt", tmp_path / "other.pt"
    truncated.write_bytes(data[: len(data) // 2])
    garbage.write_bytes(b"not a torch file" * 10)
    save_file({"weights": torch.zeros(3)}, other)
    for p in (truncated, garbage):
        with pytest.raises(EncoderFileError, match=rf"{p}: not a readable encoder file"):
            load_encoder(p)
    with pytest.raises(EncoderFileError, match=rf"{other}: not an encoder file"):
        load_encoder(other)
    with safe_open(str(out), "pt") as f:
        metadata = f.metadata()
    state = load_file(out)
    del state["phi.fc.weight"]
    save_file(state, other, metadata=metadata)
    with pytest.raises(EncoderFileError, match=rf"(?s){other}: encoder file does not rebuild.*phi.fc.weight"):
        load_encoder(other)
    with pytest.raises(EncoderFileError, match="no encoder file"):
        load_encoder(tmp_path / "missing.pt")


def test_pairs_referencing_missing_frames(videos, tmp_path):
    import pyarrow.parquet as pq

    ds, frames, pairs, report = videos[8]
    n = len(read_frames(frames))
    bad_dir = tmp_path / "pairs"
    for split in ("train", "val", "test"):
        (bad_dir / split).mkdir(parents=True)
        for shard in sorted((pairs / split).glob("part-*.parquet")):
            table = pq.read_table(shard)
            if split == "val":
                b = table["b"].to_numpy().copy()
                b[0] = n + 5
                table = table.set_column(table.column_names.index("b"), "b", [b])
            pq.write_table(table, bad_dir / split / shard.name)
    with pytest.raises(ValueError, match=rf"{bad_dir / 'val'}/part-0000.parquet: references frame {n + 5}"):
        run_tdc(ds, PAIRS.buckets, TDC, frames, bad_dir, tmp_path / "t.pt", tmp_path / "r", report)
    with pytest.raises(ValueError, match="references frame"):
        run_vae(ds, VAE, frames, bad_dir, tmp_path / "v.pt", tmp_path / "r2")
    assert not (tmp_path / "t.pt").exists()


def test_frames_of_another_grid_size(videos, tmp_path):
    ds16, frames16, _, _ = videos[16]
    _, _, pairs8, report8 = videos[8]
    with pytest.raises(ValueError, match=rf"{frames16}: frames of 16x16 grids, expected 8"):
        run_tdc(DATASETS[8], PAIRS.buckets, TDC, frames16, pairs8, tmp_path / "t.pt", tmp_path / "r", report8)


def test_runtime_plain_and_auto():
    plain = resolve_runtime(TDC, 8, plain=True)
    assert not plain.bf16 and not plain.fast_embedding and plain.device.type in ("cpu", "cuda")
    assert resolve_runtime(TDC.model_copy(update=dict(precision="fp32")), 8).bf16 is False


def test_cpu_threads():
    assert cpu_threads(3, 8) == 3 and cpu_threads(3, 16) == 3  # asked for: given
    assert cpu_threads(0, 8) == 1  # auto: 8x8 ops are too small to split
    assert cpu_threads(0, 16) == (os.cpu_count() or 1)


def test_val_size_keeps_the_first_val_pairs(videos):
    from stages.encoders.data import load_encoder_data

    ds, frames, pairs, _ = videos[8]
    full = load_encoder_data(frames, pairs, 8)
    some = load_encoder_data(frames, pairs, 8).limit_val(50)
    assert len(some.pairs["val"]) == 50 and np.array_equal(some.pairs["val"].b, full.pairs["val"].b[:50])
    assert len(some.pairs["train"]) == len(full.pairs["train"]) and some.digest() != full.digest()


@pytest.mark.parametrize(
    "raw, message",
    [
        ({"channels": 7}, r"tdc\.channels = 7: must be even"),
        ({"downsample": "avg"}, r"tdc\.downsample = 'avg': must be 'maxpool' or 'stride'"),
        ({"device": "tpu"}, r"tdc\.device = 'tpu': must be 'auto', 'cpu' or 'cuda'"),
        ({"lr": 0}, r"tdc\.lr = 0: must be greater than or equal to 0\.0000001"),
        ({"embeding_dim": 8}, r"tdc: unknown key\(s\) \['embeding_dim'\]"),
    ],
)
def test_bad_encoder_params(raw, message):
    from stages.params import ParamsError, build

    with pytest.raises(ParamsError, match=message):
        build(TdcParams, raw, "tdc")
