"""PlayCanvas's compressed PLY (``chunk`` + ``packed_*`` elements, as SuperSplat and splat-transform export): files
built here from known Gaussians by a packer that follows PlayCanvas's layout (``compressed_file``), read back
within the quantisation's tolerance, and malformed ones refused."""
import re

import numpy as np
import pytest

from cipher.cipher_addon.core.base.errors import InputError
from cipher.cipher_addon.core.io.gaussians import SH_C0, Gaussians
from cipher.cipher_addon.core.io.gaussians_ply import read_gaussians

CHUNK = 256
POSITION_BITS = (11, 10, 11)


def unorm(t: np.ndarray, bits: int) -> np.ndarray:
    """[0, 1] -> the nearest of 2^bits levels (as uint32)."""
    top = (1 << bits) - 1
    return np.clip(np.floor(np.asarray(t, np.float64) * top + 0.5), 0, top).astype(np.uint32)


def fraction(v: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    span = high - low
    return np.clip(np.where(span < 1e-5, 0.0, (v - low) / np.where(span < 1e-5, 1, span)), 0, 1)


def pack_111011(t: np.ndarray) -> np.ndarray:
    """(N, 3) fractions -> 11, 10, 11 bits from the top bit down."""
    return (unorm(t[:, 0], 11) << 21) | (unorm(t[:, 1], 10) << 11) | unorm(t[:, 2], 11)


def compressed_file(g: Gaussians, colour_ranges: bool, opacity_bytes: np.ndarray | None = None) -> bytes:
    """``g`` as PlayCanvas's compressed PLY: chunks of 256 with their ranges of positions, log scales and (with
    ``colour_ranges``) colours; colour and opacity 8 bits each, rotations as the largest component's index and
    the other three (times 1 / sqrt 2, 10 bits each); SH above degree 0 as bytes over [-4, 4]."""
    n = len(g)
    chunks = -(-n // CHUNK)
    log_scales = np.log(g.scales.astype(np.float64))
    colours = 0.5 + SH_C0 * g.sh[:, 0].astype(np.float64)
    chunk_rows, words = [], np.zeros((n, 4), np.uint32)
    for c in range(chunks):
        part = slice(c * CHUNK, min(n, (c + 1) * CHUNK))
        ranges = []
        for values in (g.means[part].astype(np.float64), np.clip(log_scales[part], -20, 20), colours[part]):
            ranges.append((values.min(axis=0), values.max(axis=0)))
        (p_lo, p_hi), (s_lo, s_hi), (c_lo, c_hi) = ranges
        if not colour_ranges:
            c_lo, c_hi = np.zeros(3), np.ones(3)
        chunk_rows.append(np.concatenate([p_lo, p_hi, s_lo, s_hi] + ([c_lo, c_hi] if colour_ranges else [])))
        words[part, 0] = pack_111011(fraction(g.means[part].astype(np.float64), p_lo, p_hi))
        words[part, 2] = pack_111011(fraction(log_scales[part], s_lo, s_hi))
        t = fraction(colours[part], c_lo, c_hi)
        alpha = unorm(g.opacities[part], 8) if opacity_bytes is None else opacity_bytes[part].astype(np.uint32)
        words[part, 3] = (unorm(t[:, 0], 8) << 24) | (unorm(t[:, 1], 8) << 16) | (unorm(t[:, 2], 8) << 8) | alpha
    q = g.rotations.astype(np.float64)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    largest = np.argmax(np.abs(q), axis=1)
    q *= np.where(q[np.arange(n), largest] < 0, -1.0, 1.0)[:, None]
    word = largest.astype(np.uint32)
    for i in range(4):
        keep = largest != i
        word[keep] = (word[keep] << 10) | unorm(q[keep, i] * np.sqrt(2) / 2 + 0.5, 10)
    words[:, 1] = word

    chunk_names = [f"{e}_{a}" for e in ("min", "max") for a in "xyz"]
    chunk_names += [f"{e}_scale_{a}" for e in ("min", "max") for a in "xyz"]
    chunk_names += [f"{e}_{c}" for e in ("min", "max") for c in "rgb"] if colour_ranges else []
    k = g.sh.shape[1]
    rest = np.concatenate([g.sh[:, 1:, c] for c in range(3)], axis=1)  # channel-major, as f_rest is
    head = ["ply", "format binary_little_endian 1.0", "comment built by the tests' packer",
            f"element chunk {chunks}", *[f"property float {p}" for p in chunk_names],
            f"element vertex {n}", *[f"property uint {p}" for p in
                                    ("packed_position", "packed_rotation", "packed_scale", "packed_color")]]
    if k > 1:
        head += [f"element sh {n}", *[f"property uchar f_rest_{i}" for i in range(3 * (k - 1))]]
    sh_bytes = np.clip(np.trunc((rest / 8 + 0.5) * 256), 0, 255).astype(np.uint8)
    return (("\n".join(head + ["end_header"]) + "\n").encode() + np.asarray(chunk_rows, "<f4").tobytes()
            + words.astype("<u4").tobytes() + (sh_bytes.tobytes() if k > 1 else b""))


def known_gaussians(n=300, degree=1, seed=0) -> Gaussians:
    """Two chunks (the second partial) in different places and of different sizes."""
    rng = np.random.default_rng(seed)
    means = rng.uniform(-1, 1, (n, 3)) * [2, 1, 0.5]
    means[CHUNK:] = means[CHUNK:] * 10 + 100
    q = rng.normal(size=(n, 4))
    return Gaussians(means=means.astype(np.float32), scales=np.exp(rng.uniform(-7, 0, (n, 3))).astype(np.float32),
                     rotations=(q / np.linalg.norm(q, axis=1, keepdims=True)).astype(np.float32),
                     opacities=rng.uniform(0.01, 0.99, n).astype(np.float32),
                     sh=rng.uniform(-1.7, 1.7, (n, (degree + 1) ** 2, 3)).astype(np.float32))


def chunk_spans(values: np.ndarray) -> np.ndarray:
    """(N, D) values -> (N, D) the max - min of each one's chunk."""
    out = np.empty_like(values, np.float64)
    for c in range(0, len(values), CHUNK):
        out[c:c + CHUNK] = np.ptp(values[c:c + CHUNK].astype(np.float64), axis=0)
    return out


@pytest.mark.parametrize("colour_ranges", [True, False], ids=["chunk colours", "colours over [0, 1]"])
@pytest.mark.parametrize("degree", [0, 1, 3])
def test_known_gaussians_come_back_within_the_quantisation(tmp_path, colour_ranges, degree):
    g = known_gaussians(degree=degree)
    path = tmp_path / "scene.compressed.ply"
    path.write_bytes(compressed_file(g, colour_ranges))
    back = read_gaussians(path)
    assert len(back) == 300 and back.sh_degree == degree and back.extra == {} and back.features is None
    eps = 1e-5  # float32 rounding of the ranges and of the decoded values
    # Positions and log scales: half a step of 2^bits - 1 levels over the chunk's range.
    half_steps = 0.5 / (np.array([2 ** b - 1 for b in POSITION_BITS]))
    assert np.all(np.abs(back.means - g.means) <= chunk_spans(g.means) * half_steps + eps * (1 + np.abs(g.means)))
    log_error = np.abs(np.log(back.scales.astype(np.float64)) - np.log(g.scales.astype(np.float64)))
    assert np.all(log_error <= chunk_spans(np.log(g.scales)) * half_steps + eps)
    # Colours: half of one 255th of the chunk's colour range (or of [0, 1]); opacity half of 1/255.
    colours = 0.5 + SH_C0 * g.sh[:, 0].astype(np.float64)
    span = chunk_spans(colours) if colour_ranges else 1.0
    assert np.all(np.abs(back.colours - colours) <= span * 0.5 / 255 + eps)
    assert np.all(np.abs(back.opacities - g.opacities) <= 0.5 / 255 + eps)
    # Rotations (up to sign): each stored component within half a step of 1023 levels over [-1/sqrt 2, 1/sqrt 2],
    # the largest, recomputed from the unit norm, within 3 times that (|d m| <= sum |a_i| step / m, m >= 1/2).
    step = np.sqrt(2) * 0.5 / 1023
    sign = np.sign(np.sum(back.rotations * g.rotations, axis=1))[:, None]
    assert np.all(np.abs(back.rotations * sign - g.rotations) <= 3 * step + eps)
    # SH above degree 0: bytes over [-4, 4] read at their centres, half of 8 / 256 away.
    np.testing.assert_array_less(np.abs(back.sh[:, 1:] - g.sh[:, 1:]), 0.5 * 8 / 256 + eps)
    # the quantisation is really there: the values differ from the originals by more than float32 rounding
    assert np.abs(back.means - g.means).max() > 1e-4


def test_decoded_values_are_the_layouts_exact_fractions(tmp_path):
    """One splat per extreme: the lowest and highest words give the chunk's bounds, opacity bytes 0 and 255 give
    opacities 0 and 1, and the rotation's largest component sits where its 2 bits say."""
    g = known_gaussians(n=4, degree=0)
    g.means[:] = [[0, 0, 0], [1, 2, 3], [0.5, 1, 1.5], [0.25, 0.5, 0.75]]
    g.rotations[:] = [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 0, -1], [0.5, 0.5, 0.5, 0.5]]
    path = tmp_path / "exact.ply"
    path.write_bytes(compressed_file(g, colour_ranges=True, opacity_bytes=np.array([0, 255, 128, 1])))
    back = read_gaussians(path)
    np.testing.assert_array_equal(back.means[:2], [[0, 0, 0], [1, 2, 3]])
    assert list(back.opacities[:2]) == [0.0, 1.0]
    np.testing.assert_allclose(back.opacities[2:], [128 / 255, 1 / 255], rtol=1e-6)
    np.testing.assert_allclose(back.rotations[:3], [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 0, 1]], atol=1e-3)
    assert np.all(np.isfinite(back.sh))


def layout(**changes) -> bytes:
    """A valid compressed file with header lines replaced ({old line: new line})."""
    blob = compressed_file(known_gaussians(n=300, degree=1), colour_ranges=True)
    head, data = blob.split(b"end_header\n")
    for old, new in changes.items():
        assert old.encode() in head
        head = head.replace(old.encode(), new.encode())
    return head + b"end_header\n" + data


MALFORMED = {
    "no chunk element": (layout(**{"element chunk 2": "element box 2"}), "no chunk element"),
    "chunk rows": (layout(**{"element chunk 2": "element chunk 1"}), "300 splats need 2 chunk rows"),
    "chunk range missing": (layout(**{"property float max_scale_y": "property float max_scale_q"}),
                            "the chunk element lacks max_scale_y"),
    "half the colour ranges": (layout(**{"property float max_b": "property float other"}),
                               "has some of min_r min_g min_b max_r max_g max_b but not all"),
    "packed as int": (layout(**{"property uint packed_scale": "property int packed_scale"}),
                      "uint properties packed_position packed_rotation packed_scale packed_color"),
    "packed_color missing": (layout(**{"property uint packed_color": "property uint colour"}),
                             "packed_color is missing"),
    "sh as floats": (layout(**{"property uchar f_rest_3": "property float f_rest_3"}) + bytes(3 * 300),
                     "9, 24 or 45 uchar"),
    "sh rows": (layout(**{"element sh 300": "element sh 299"}), "the sh element has 299 rows for 300 splats"),
}


@pytest.mark.parametrize("case", list(MALFORMED))
def test_malformed_compressed_files_are_refused_naming_the_problem(tmp_path, case):
    blob, message = MALFORMED[case]
    path = tmp_path / "bad.ply"
    path.write_bytes(blob)
    with pytest.raises(InputError, match=re.escape(f"{path}: compressed (PlayCanvas) PLY: ") + ".*" + message):
        read_gaussians(path)
