"""ResidualGP (EQgp) against scikit-learn's GaussianProcessRegressor and a full numpy refit."""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np
import pytest
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel

from lapctl.config.models import GPConfig
from lapctl.exceptions import LapctlError
from lapctl.gp import ResidualGP, input_names, read_offline_samples, se_kernel

D = 8
CFG = GPConfig(offline_max=50, window=30)  # sigma_f^2 0.1, l 0.5, sigma_n^2 1e-3


def _samples(rng: np.random.Generator, m: int) -> tuple[np.ndarray, np.ndarray]:
    Z = rng.normal(size=(m, D)) * 0.4
    Y = np.stack([np.sin(2.0 * Z[:, 0]) + Z[:, 3], np.cos(Z[:, 1]) * Z[:, 2]], axis=1) * 0.1
    return Z, Y + rng.normal(size=(m, 2)) * 0.01


def _sklearn(
    Z: np.ndarray, Y: np.ndarray, Zs: np.ndarray, cfg: GPConfig = CFG, ls: object = None
) -> tuple[np.ndarray, np.ndarray]:
    """sklearn mean (m, 2) and variance (m,) of the same fixed kernel; alpha is the noise."""
    length_scale = cfg.length_scale if ls is None else ls
    kernel = ConstantKernel(cfg.signal_variance, "fixed") * RBF(length_scale, "fixed")
    gpr = GaussianProcessRegressor(
        kernel=kernel, alpha=cfg.noise_variance, optimizer=None, normalize_y=False
    ).fit(Z, Y)
    mean, std = gpr.predict(Zs, return_std=True)
    # For 2-D targets sklearn gives one std column per output; both equal the shared variance.
    assert std.shape == (Zs.shape[0], 2)
    np.testing.assert_allclose(std[:, 0], std[:, 1], rtol=0, atol=1e-15)
    return mean, std[:, 0] ** 2


def _refit(gp: ResidualGP, Zs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean and latent variance recomputed from scratch on gp.data() with numpy.linalg.solve."""
    Z, Y = gp.data()
    lam = se_kernel(Z, Z, gp.signal_variance, gp.length_scales) + gp.noise_variance * np.eye(len(Z))
    ks = se_kernel(Zs, Z, gp.signal_variance, gp.length_scales)
    mean = ks @ np.linalg.solve(lam, Y)
    var = gp.signal_variance - np.einsum("ij,ji->i", ks, np.linalg.solve(lam, ks.T))
    return mean, var


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(42)


@pytest.fixture
def queries(rng: np.random.Generator) -> np.ndarray:
    return rng.normal(size=(10, D)) * 0.4


def test_offline_only_matches_sklearn(rng: np.random.Generator, queries: np.ndarray) -> None:
    Z, Y = _samples(rng, 50)
    gp = ResidualGP(CFG, D)
    assert gp.set_offline(Z, Y) == 50
    Zs = np.vstack([queries, Z[:3]])  # training inputs too, where the variance is small
    mean, var = gp.predict(Zs)
    m_ref, v_ref = _sklearn(Z, Y, Zs)
    assert mean.shape == (13, 2) and var.shape == (13,)
    np.testing.assert_allclose(mean, m_ref, rtol=0, atol=1e-8)
    np.testing.assert_allclose(var, v_ref, rtol=0, atol=1e-8)
    # The predictions are not trivial: the mean follows the data, the variance is data-dependent.
    assert np.abs(mean).max() > 0.02
    assert var[10:].max() < CFG.noise_variance < 0.5 * CFG.signal_variance < var[:10].max()


def test_variance_is_latent_not_noisy(rng: np.random.Generator, queries: np.ndarray) -> None:
    Z, Y = _samples(rng, 40)
    gp = ResidualGP(CFG, D)
    gp.set_offline(Z, Y)
    _, var = gp.predict(queries)
    # The same model with the noise in the kernel predicts the noisy observation: var + sigma_n^2.
    kernel = ConstantKernel(CFG.signal_variance, "fixed") * RBF(CFG.length_scale, "fixed")
    noisy = GaussianProcessRegressor(
        kernel=kernel + WhiteKernel(CFG.noise_variance, "fixed"), alpha=0.0, optimizer=None
    ).fit(Z, Y)
    _, std = noisy.predict(queries, return_std=True)
    np.testing.assert_allclose(std[:, 0] ** 2, var + CFG.noise_variance, rtol=0, atol=1e-8)


def test_offline_plus_partial_window_matches_sklearn(
    rng: np.random.Generator, queries: np.ndarray
) -> None:
    Z, Y = _samples(rng, 50)
    Zw, Yw = _samples(rng, 12)
    gp = ResidualGP(CFG, D)
    gp.set_offline(Z, Y)
    for z, y in zip(Zw, Yw, strict=True):
        assert gp.add_sample(z, y)
    assert (gp.n_offline, gp.n_window, gp.n_samples) == (50, 12, 62)
    Za, Ya = gp.data()
    np.testing.assert_array_equal(Za, np.vstack([Z, Zw]))
    np.testing.assert_array_equal(Ya, np.vstack([Y, Yw]))
    mean, var = gp.predict(queries)
    m_ref, v_ref = _sklearn(Za, Ya, queries)
    np.testing.assert_allclose(mean, m_ref, rtol=0, atol=1e-8)
    np.testing.assert_allclose(var, v_ref, rtol=0, atol=1e-8)


def test_wrapped_window_matches_sklearn_and_keeps_latest(
    rng: np.random.Generator, queries: np.ndarray
) -> None:
    Z, Y = _samples(rng, 50)
    gp = ResidualGP(CFG, D)
    gp.set_offline(Z, Y)
    n_online = 4 * CFG.window + 7
    Zw, Yw = _samples(rng, n_online)
    for k, (z, y) in enumerate(zip(Zw, Yw, strict=True)):
        gp.add_sample(z, y)
        if k in (29, 30, 61, n_online - 1):  # full, first wrap, second wrap, end
            Za, Ya = gp.data()
            m_ref, v_ref = _sklearn(Za, Ya, queries)
            mean, var = gp.predict(queries)
            np.testing.assert_allclose(mean, m_ref, rtol=0, atol=1e-8)
            np.testing.assert_allclose(var, v_ref, rtol=0, atol=1e-8)
    assert gp.n_samples == 80
    Za, _ = gp.data()
    np.testing.assert_array_equal(Za[:50], Z)
    # Online sample k sits in window slot k % window; the window holds exactly the last 30.
    last = range(n_online - CFG.window, n_online)
    np.testing.assert_array_equal(Za[[50 + k % CFG.window for k in last]], Zw[list(last)])


def test_incremental_equals_full_refit(rng: np.random.Generator, queries: np.ndarray) -> None:
    Z, Y = _samples(rng, 50)
    gp = ResidualGP(CFG, D)
    gp.set_offline(Z, Y)
    Zw, Yw = _samples(rng, 200)
    for z, y in zip(Zw, Yw, strict=True):
        gp.add_sample(z, y)
    mean, var = gp.predict(queries)
    m_ref, v_ref = _refit(gp, queries)
    np.testing.assert_allclose(mean, m_ref, rtol=0, atol=1e-10)
    np.testing.assert_allclose(var, v_ref, rtol=0, atol=1e-10)
    # A fresh GP built in one go from the same 80 samples (the rebuild path) agrees as well.
    fresh = ResidualGP(GPConfig(offline_max=80, window=30), D)
    fresh.set_offline(*gp.data())
    m_f, v_f = fresh.predict(queries)
    np.testing.assert_allclose(mean, m_f, rtol=0, atol=1e-10)
    np.testing.assert_allclose(var, v_f, rtol=0, atol=1e-10)


def test_set_offline_keeps_window_and_clear_window(
    rng: np.random.Generator, queries: np.ndarray
) -> None:
    gp = ResidualGP(CFG, D)
    Zw, Yw = _samples(rng, 45)
    for z, y in zip(Zw, Yw, strict=True):
        gp.add_sample(z, y)
    Z, Y = _samples(rng, 20)
    gp.set_offline(Z, Y)
    assert (gp.n_offline, gp.n_window) == (20, 30)
    Za, _ = gp.data()
    np.testing.assert_array_equal(Za[:20], Z)
    np.testing.assert_array_equal(np.sort(Za[20:], axis=0), np.sort(Zw[-30:], axis=0))
    mean, var = gp.predict(queries)
    m_ref, v_ref = _refit(gp, queries)
    np.testing.assert_allclose(mean, m_ref, rtol=0, atol=1e-10)
    np.testing.assert_allclose(var, v_ref, rtol=0, atol=1e-10)
    # New samples after the move still replace the oldest window sample.
    z_new, y_new = _samples(rng, 1)
    gp.add_sample(z_new[0], y_new[0])
    Za, _ = gp.data()
    assert gp.n_samples == 50
    assert any(np.array_equal(row, z_new[0]) for row in Za[20:])
    m2, v2 = gp.predict(queries)
    m2_ref, v2_ref = _refit(gp, queries)
    np.testing.assert_allclose(m2, m2_ref, rtol=0, atol=1e-10)
    np.testing.assert_allclose(v2, v2_ref, rtol=0, atol=1e-10)
    gp.clear_window()
    assert (gp.n_offline, gp.n_window) == (20, 0)
    m3, v3 = gp.predict(queries)
    m3_ref, v3_ref = _sklearn(Z, Y, queries)
    np.testing.assert_allclose(m3, m3_ref, rtol=0, atol=1e-8)
    np.testing.assert_allclose(v3, v3_ref, rtol=0, atol=1e-8)


def test_truncates_offline_to_offline_max(rng: np.random.Generator, queries: np.ndarray) -> None:
    Z, Y = _samples(rng, 70)
    gp = ResidualGP(CFG, D)
    assert gp.set_offline(Z, Y) == 50
    mean, var = gp.predict(queries)
    m_ref, v_ref = _sklearn(Z[:50], Y[:50], queries)
    np.testing.assert_allclose(mean, m_ref, rtol=0, atol=1e-8)
    np.testing.assert_allclose(var, v_ref, rtol=0, atol=1e-8)


def test_window_only_and_window_of_one(rng: np.random.Generator, queries: np.ndarray) -> None:
    cfg = GPConfig(offline_max=0, window=1)
    gp = ResidualGP(cfg, D)
    Zw, Yw = _samples(rng, 3)
    for z, y in zip(Zw, Yw, strict=True):
        gp.add_sample(z, y)
    assert gp.n_samples == 1
    mean, var = gp.predict(queries)
    m_ref, v_ref = _sklearn(Zw[-1:], Yw[-1:], queries, cfg)
    np.testing.assert_allclose(mean, m_ref, rtol=0, atol=1e-8)
    np.testing.assert_allclose(var, v_ref, rtol=0, atol=1e-8)


def test_anisotropic_length_scales_match_sklearn(
    rng: np.random.Generator, queries: np.ndarray
) -> None:
    ls = np.linspace(0.3, 1.0, D)
    Z, Y = _samples(rng, 50)
    gp = ResidualGP(CFG, D, length_scales=ls)
    gp.set_offline(Z, Y)
    gp.add_sample(queries[0] + 0.01, [0.05, -0.02])
    mean, var = gp.predict(queries)
    m_ref, v_ref = _sklearn(*gp.data(), queries, ls=ls)
    np.testing.assert_allclose(mean, m_ref, rtol=0, atol=1e-8)
    np.testing.assert_allclose(var, v_ref, rtol=0, atol=1e-8)


def test_no_data_returns_prior(queries: np.ndarray) -> None:
    gp = ResidualGP(CFG, D)
    mean, var = gp.predict(queries)
    np.testing.assert_array_equal(mean, np.zeros((10, 2)))
    np.testing.assert_array_equal(var, np.full(10, CFG.signal_variance))
    gp.add_sample(queries[0], [0.1, 0.2])
    assert gp.predict(queries)[1][0] < 0.01
    gp.clear_window()
    np.testing.assert_array_equal(gp.predict(queries)[1], np.full(10, CFG.signal_variance))
    m0, v0 = gp.predict(np.zeros((0, D)))
    assert m0.shape == (0, 2) and v0.shape == (0,)


def test_rejects_non_finite_samples(rng: np.random.Generator, queries: np.ndarray) -> None:
    Z, Y = _samples(rng, 50)
    gp = ResidualGP(CFG, D)
    gp.set_offline(Z, Y)
    gp.add_sample(Z[0] + 0.1, [0.0, 0.1])
    mean0, var0 = gp.predict(queries)
    bad_z = queries[0].copy()
    bad_z[3] = np.nan
    assert gp.add_sample(bad_z, [0.0, 0.0]) is False
    assert gp.add_sample(queries[0], [np.inf, 0.0]) is False
    assert gp.n_rejected == 2 and gp.n_samples == 51
    mean1, var1 = gp.predict(queries)
    np.testing.assert_array_equal(mean1, mean0)
    np.testing.assert_array_equal(var1, var0)
    Zn = Z.copy()
    Zn[7, 2] = np.inf
    with pytest.raises(
        LapctlError, match=r"set_offline: 1 non-finite sample\(s\), first rows \[7\]"
    ):
        gp.set_offline(Zn, Y)
    assert gp.n_samples == 51  # unchanged after a refused set_offline
    with pytest.raises(LapctlError, match="non-finite"):
        gp.predict(np.full((1, D), np.nan))


def test_on_sample_hooks_see_every_sample_and_its_outcome(rng: np.random.Generator) -> None:
    Z, Y = _samples(rng, 4)
    gp = ResidualGP(CFG, D)
    seen: list[tuple[np.ndarray, np.ndarray, bool]] = []
    gp.on_sample.append(lambda z, y, ok: seen.append((z.copy(), y.copy(), ok)))
    gp.on_sample.append(lambda z, y, ok: seen.append((z.copy(), y.copy(), ok)))
    assert gp.add_sample(Z[0], Y[0])
    bad = Z[1].copy()
    bad[2] = np.nan
    assert not gp.add_sample(bad, Y[1])
    with pytest.raises(LapctlError):
        gp.add_sample(Z[2][:-1], Y[2])  # a wrong shape raises before the hooks
    assert [ok for _, _, ok in seen] == [True, True, False, False]
    np.testing.assert_array_equal(seen[0][0], Z[0])
    np.testing.assert_array_equal(seen[0][1], Y[0])
    np.testing.assert_array_equal(seen[2][0], bad)
    # The hooks see the sample after it is in the window.
    gp2 = ResidualGP(CFG, D)
    gp2.on_sample.append(lambda z, y, ok: seen.append((gp2.data()[0][-1].copy(), y, ok)))
    gp2.add_sample(Z[3], Y[3])
    np.testing.assert_array_equal(seen[-1][0], Z[3])


@pytest.mark.parametrize(
    ("z", "y"),
    [(np.zeros(D + 1), np.zeros(2)), (np.zeros(D), np.zeros(3)), (np.zeros((1, D)), np.zeros(2))],
)
def test_add_sample_wrong_shape_raises(z: np.ndarray, y: np.ndarray) -> None:
    gp = ResidualGP(CFG, D)
    with pytest.raises(LapctlError, match=r"add_sample needs z \(8,\) and y \(2,\)"):
        gp.add_sample(z, y)
    assert gp.n_samples == 0


@pytest.mark.parametrize(
    ("Z", "Y", "match"),
    [
        (np.zeros((5, D - 1)), np.zeros((5, 2)), r"Z must have shape \(m, 8\)"),
        (np.zeros((5, D)), np.zeros((4, 2)), r"Y must have shape \(5, 2\)"),
        (np.zeros((5, D)), np.zeros((5, 1)), r"Y must have shape \(5, 2\)"),
        ([["a"] * D], [[0.0, 0.0]], "numeric"),
    ],
)
def test_set_offline_wrong_shape_raises(Z: object, Y: object, match: str) -> None:
    gp = ResidualGP(CFG, D)
    with pytest.raises(LapctlError, match=match):
        gp.set_offline(Z, Y)  # type: ignore[arg-type]


def test_predict_wrong_shape_raises() -> None:
    gp = ResidualGP(CFG, D)
    with pytest.raises(LapctlError, match=r"predict needs Zs \(m, 8\)"):
        gp.predict(np.zeros(D))
    with pytest.raises(LapctlError, match=r"predict needs Zs \(m, 8\)"):
        gp.predict(np.zeros((3, D - 2)))


def test_input_names_and_constructor_checks() -> None:
    assert input_names(["s", "u"], 3) == ["s_u_f", "s_v_f", "u0", "u1", "u2"]
    assert ResidualGP(CFG, 8).feature_names == tuple(input_names(["s", "u"], 6))
    assert ResidualGP(GPConfig(features=["s", "u", "q"]), 14).feature_names[-1] == "q5"
    with pytest.raises(LapctlError, match="does not fit GP features"):
        ResidualGP(CFG, 1)
    with pytest.raises(LapctlError, match="does not fit GP features"):
        ResidualGP(GPConfig(features=["s", "u", "q"]), 9)
    assert ResidualGP(CFG, 3, feature_names=["a", "b", "c"]).n_inputs == 3
    with pytest.raises(LapctlError, match="distinct names"):
        ResidualGP(CFG, 3, feature_names=["a", "a", "c"])
    with pytest.raises(LapctlError, match="positive integer"):
        ResidualGP(CFG, 0)
    with pytest.raises(LapctlError, match="length_scales"):
        ResidualGP(CFG, D, length_scales=np.full(D - 1, 0.5))


def test_noise_too_small_gives_clear_error() -> None:
    gp = ResidualGP(GPConfig(noise_variance=1e-30), 2, feature_names=["a", "b"])
    gp.add_sample([0.1, 0.2], [1.0, 0.0])
    gp.add_sample([0.1, 0.2], [1.0, 0.0])  # identical input: Lambda singular in doubles
    with pytest.raises(LapctlError, match="not numerically positive definite"):
        gp.predict(np.zeros((1, 2)))


# ----------------------------------------------------------------------- files


def _offline_gp(rng: np.random.Generator) -> tuple[ResidualGP, np.ndarray, np.ndarray]:
    Z, Y = _samples(rng, 50)
    gp = ResidualGP(CFG, D)
    gp.set_offline(Z, Y)
    return gp, Z, Y


def test_save_load_round_trip(
    rng: np.random.Generator, queries: np.ndarray, tmp_path: Path
) -> None:
    gp, Z, Y = _offline_gp(rng)
    gp.add_sample(queries[1], [0.3, 0.3])  # window samples are not saved
    path = tmp_path / "offline.npz"
    gp.save_offline(path)
    assert not (tmp_path / "offline.npz.tmp").exists()
    with np.load(path) as data:
        assert sorted(data.files) == sorted(
            ["Z", "Y", "format", "version", "feature_names", "n_inputs"]
        )
        assert list(data["feature_names"]) == list(gp.feature_names)
        assert int(data["n_inputs"]) == D
    other = ResidualGP(CFG, D)
    Zl, Yl = other.load_offline(path)
    np.testing.assert_array_equal(Zl, Z)
    np.testing.assert_array_equal(Yl, Y)
    assert other.n_samples == 50
    gp.clear_window()
    np.testing.assert_array_equal(other.predict(queries)[0], gp.predict(queries)[0])
    np.testing.assert_array_equal(other.predict(queries)[1], gp.predict(queries)[1])


def test_load_mismatched_features_raises(rng: np.random.Generator, tmp_path: Path) -> None:
    gp, _, _ = _offline_gp(rng)
    path = tmp_path / "offline.npz"
    gp.save_offline(path)
    # Same width (8) but other features: s + q on a 6-joint arm.
    other = ResidualGP(GPConfig(features=["s", "q"]), D)
    with pytest.raises(LapctlError, match=r"recorded for inputs \['s_u_f', 's_v_f', 'u0'"):
        other.load_offline(path)
    with pytest.raises(LapctlError, match=r"n_inputs=8\), this GP uses .*n_inputs=5"):
        read_offline_samples(path, input_names(["s", "u"], 3))


def _rewrite(path: Path, **override: object) -> None:
    with np.load(path) as data:
        fields = {k: data[k] for k in data.files}
    fields.update(override)
    for k in [k for k, v in fields.items() if v is None]:
        del fields[k]
    np.savez(path, **fields)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("override", "match"),
    [
        ({"format": np.array("something-else")}, "format 'something-else'"),
        ({"version": np.array(7)}, "version 7"),
        ({"Y": None}, r"missing keys \['Y'\]"),
        ({"Y": np.zeros((49, 2))}, r"Y must have shape \(50, 2\)"),
        ({"Z": np.zeros((50, 7))}, r"Z must have shape \(m, 8\)"),
        ({"Y": np.full((50, 2), np.nan)}, "non-finite"),
        ({"Z": np.full((50, D), "x")}, "numeric"),
    ],
)
def test_load_bad_content_raises(
    rng: np.random.Generator, tmp_path: Path, override: dict[str, object], match: str
) -> None:
    gp, _, _ = _offline_gp(rng)
    path = tmp_path / "offline.npz"
    gp.save_offline(path)
    _rewrite(path, **override)
    with pytest.raises(LapctlError, match=match):
        ResidualGP(CFG, D).load_offline(path)


def test_load_corrupted_file_raises(rng: np.random.Generator, tmp_path: Path) -> None:
    gp, _, _ = _offline_gp(rng)
    path = tmp_path / "offline.npz"
    gp.save_offline(path)
    raw = path.read_bytes()
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(raw[: len(raw) // 2])
    text = tmp_path / "text.npz"
    text.write_text("not a numpy file\n")
    flipped = tmp_path / "flipped.npz"
    flipped_bytes = bytearray(raw)
    with zipfile.ZipFile(path) as zf:
        info = zf.getinfo("Z.npy")
        start = info.header_offset + 30 + len(info.filename) + len(info.extra) + 200
    flipped_bytes[start] ^= 0xFF  # inside the Z data: a CRC error on read
    flipped.write_bytes(bytes(flipped_bytes))
    for bad in (truncated, text, flipped, tmp_path / "missing.npz"):
        with pytest.raises(LapctlError, match="unreadable or corrupted"):
            ResidualGP(CFG, D).load_offline(bad)
