"""Hostile PLY files: headers whose counts or property indices would take all memory, misnumbered and non-finite
properties, and seeded mutations of small valid files. Every read must end in the Gaussians or in one of the
project's own errors (``CipherError``), in bounded memory. The reads run in a child process whose address space
is limited (``MEMORY_LIMIT``), so a regression fails the test instead of exhausting the machine."""
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np

MEMORY_LIMIT = 2 << 30
"""The child's address space, bytes (numpy and the reader need about 0.5 GiB of it)."""
PEAK_LIMIT = 32 << 20
"""The most that reading one of these files (at most a few kB) may allocate, bytes (``tracemalloc``)."""
CPU_LIMIT_S = 60
"""The child's CPU time, seconds (it needs about 3)."""
FUZZ_COUNT = 1500
"""Mutated files read per run (about 3 s)."""


def read_each(folder: Path) -> None:
    """The child: read every file of ``folder`` as Gaussians and as points; print one JSON line per file and
    reader: its name, the outcome (``ok``, ``CipherError`` or the unexpected exception's type), the message and
    the peak allocation."""
    import resource
    import tracemalloc

    resource.setrlimit(resource.RLIMIT_AS, (MEMORY_LIMIT, MEMORY_LIMIT))
    resource.setrlimit(resource.RLIMIT_CPU, (CPU_LIMIT_S, CPU_LIMIT_S))
    from cipher.cipher_addon.core.base.errors import CipherError
    from cipher.cipher_addon.core.io.gaussians_ply import read_gaussians
    from cipher.cipher_addon.core.io.ply import read_points

    tracemalloc.start()
    for path in sorted(folder.iterdir()):
        for reader in (read_gaussians, read_points):
            tracemalloc.reset_peak()
            try:
                result = reader(path)
                outcome, message = "ok", ""
                if reader is read_gaussians:
                    arrays = [result.means, result.scales, result.rotations, result.opacities, result.sh]
                    if not all(np.isfinite(a).all() for a in arrays):
                        outcome, message = "non-finite", "read Gaussians hold NaN or infinity"
            except CipherError as e:
                outcome, message = "CipherError", str(e)
            except BaseException as e:  # noqa: B036 - what the test is looking for
                outcome, message = type(e).__name__, str(e)[:300]
            peak = tracemalloc.get_traced_memory()[1]
            print(json.dumps({"file": path.name, "reader": reader.__name__, "outcome": outcome,
                              "message": message, "peak": peak}), flush=True)


def read_in_child(folder: Path) -> list[dict]:
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
    done = subprocess.run([sys.executable, __file__, str(folder)], capture_output=True, text=True, timeout=4 * CPU_LIMIT_S,
                          env=env)
    assert done.returncode == 0, f"the reading child ended with {done.returncode}: {done.stderr[-3000:]}"
    return [json.loads(line) for line in done.stdout.splitlines()]


# ---------------------------------------------------------------------------------------------- files to start from

PROPS = ["x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2", "f_rest_0", "f_rest_1", "f_rest_2", "f_rest_3", "f_rest_4",
         "f_rest_5", "f_rest_6", "f_rest_7", "f_rest_8", "opacity", "scale_0", "scale_1", "scale_2",
         "rot_0", "rot_1", "rot_2", "rot_3", "semantic_0", "semantic_1"]


def standard_file(rows: np.ndarray | None = None, props=PROPS, fmt="binary_little_endian", count=None,
                  before=b"") -> bytes:
    """A 3DGS PLY of float properties ``props`` (SH degree 1, two features by default) and 3 rows of values;
    ``before``: header lines of an element before the vertices (declared only)."""
    if rows is None:
        rows = np.random.default_rng(0).uniform(-1, 1, (3, len(props)))
    head = ["ply", f"format {fmt} 1.0", "comment hostile", before.decode().strip(), f"element vertex {len(rows) if count is None else count}",
            *[f"property float {p}" for p in props], "end_header"]
    if fmt == "ascii":
        data = "".join(" ".join(f"{v:.6g}" for v in r) + "\n" for r in rows).encode()
    else:
        order = ">" if fmt == "binary_big_endian" else "<"
        data = np.ascontiguousarray(rows, order + "f4").tobytes()
    return ("\n".join(line for line in head if line) + "\n").encode() + data


def with_value(prop: str, value: float, row: int = 1) -> bytes:
    rows = np.random.default_rng(0).uniform(-1, 1, (3, len(PROPS)))
    rows[row, PROPS.index(prop)] = value
    return standard_file(rows)


def renamed(old: str, new: str) -> bytes:
    return standard_file(props=[new if p == old else p for p in PROPS])


HOSTILE = {
    # defect 1: counts that no file of this size can hold are refused before anything is allocated
    "10^12 vertices": (standard_file(count=10 ** 12), "truncated PLY: 1000000000000 vertex rows need"),
    "10^12 vertices, ascii": (standard_file(count=10 ** 12, fmt="ascii"), "1000000000000 vertex rows declared"),
    "10^12 rows before the vertices": (standard_file(before=b"element camera 1000000000000\nproperty double fx\n"),
                                       "truncated PLY: 1000000000000 camera rows"),
    "a 5000-digit count": (standard_file().replace(b"vertex 3", b"vertex " + b"9" * 5000),
                           "malformed PLY element line"),
    "no vertex properties": (b"ply\nformat ascii 1.0\nelement vertex 10000000\nend_header\n",
                             "the PLY vertex element has no properties"),
    # defect 2: property indices far beyond the number of properties
    "f_rest_1000000000": (renamed("f_rest_8", "f_rest_1000000000"), "missing f_rest_8"),
    "semantic_10000000000": (standard_file(props=PROPS[:-2] + ["semantic_10000000000"]), "missing semantic_0"),
    # defect 3: numbers written with leading zeros
    "f_rest_00": (renamed("f_rest_0", "f_rest_00"), "vertex property f_rest_00 is no 3DGS property"),
    "scale_3": (standard_file(props=PROPS + ["scale_3"], rows=np.zeros((3, len(PROPS) + 1))),
                "vertex property scale_3 is no 3DGS property"),
    # defect 7: values that give no finite Gaussian
    "NaN position": (with_value("y", np.nan), "vertex 1 of 3 holds a value in x y z that is no finite number"),
    "infinite colour": (with_value("f_dc_2", -np.inf), "vertex 1 of 3 holds a value in f_dc_0 f_dc_1 f_dc_2"),
    "NaN SH": (with_value("f_rest_5", np.nan, row=2), "vertex 2 of 3 holds a value in f_dc_0 f_dc_1 f_dc_2 or f_rest"),
    "NaN opacity": (with_value("opacity", np.nan), "holds a value in opacity"),
    "infinite rotation": (with_value("rot_3", np.inf), "holds a value in rot_0..3"),
    "log scale 100": (with_value("scale_1", 100.0), "holds a value in scale_0..2"),
    "NaN feature": (with_value("semantic_1", np.nan), "holds a value in semantic_"),
    "ascii nan": (standard_file(np.full((3, len(PROPS)), np.nan), fmt="ascii"), "vertex 0 of 3 holds a value in x y z"),
    "ascii 300 in a uchar": (b"ply\nformat ascii 1.0\nelement vertex 1\nproperty uchar x\nend_header\n300\n",
                             "ASCII PLY vertex 0 holds 300.0 in property x, which its type \\(u1\\) cannot hold"),
}
"""name -> (file, what the error must say when read as Gaussians)."""


def test_hostile_files_are_refused_naming_the_problem_in_bounded_memory(tmp_path):
    for i, (blob, _) in enumerate(HOSTILE.values()):
        (tmp_path / f"{i:03d}.ply").write_bytes(blob)
    results = read_in_child(tmp_path)
    assert len(results) == 2 * len(HOSTILE)
    for (name, (_, message)), got in zip(HOSTILE.items(), results[::2]):
        assert got["outcome"] == "CipherError", (name, got)
        assert re.search(message, got["message"]), (name, got["message"])
        assert got["peak"] < PEAK_LIMIT, (name, got["peak"])
    assert all(r["outcome"] in ("ok", "CipherError") and r["peak"] < PEAK_LIMIT for r in results[1::2])
    as_points = {name: got for name, got in zip(HOSTILE, results[1::2])}
    assert re.search("vertex 1 of 3 has a position \\(x y z\\) that is no finite number",
                     as_points["NaN position"]["message"]), as_points["NaN position"]


def test_infinite_opacity_logits_and_minus_infinite_log_scales_are_limits_not_errors(tmp_path):
    from cipher.cipher_addon.core.io.gaussians_ply import read_gaussians

    rows = np.zeros((2, len(PROPS)))
    rows[:, PROPS.index("rot_0")] = 1
    rows[:, PROPS.index("opacity")] = [np.inf, -np.inf]
    rows[0, PROPS.index("scale_2")] = -np.inf
    (tmp_path / "limits.ply").write_bytes(standard_file(rows))
    g = read_gaussians(tmp_path / "limits.ply")
    assert list(g.opacities) == [1.0, 0.0] and g.scales[0, 2] == 0 and g.scales[1, 2] == 1


# ---------------------------------------------------------------------------------------------- seeded mutations

def seeds(folder: Path) -> list[bytes]:
    """Small valid files of each kind the reader accepts (``folder``: where to write one)."""
    from cipher.cipher_addon.core.io.gaussians import Gaussians
    from cipher.cipher_addon.core.io.gaussians_ply import write_gaussians
    from core.test_compressed_ply import compressed_file  # the compressed layout, by the tests' own packer

    out = [standard_file(), standard_file(fmt="ascii"), standard_file(fmt="binary_big_endian")]
    rng = np.random.default_rng(1)
    n = 5
    q = rng.normal(size=(n, 4))
    g = Gaussians(means=rng.normal(size=(n, 3)).astype(np.float32), scales=np.full((n, 3), 0.1, np.float32),
                  rotations=(q / np.linalg.norm(q, axis=1, keepdims=True)).astype(np.float32),
                  opacities=np.full(n, 0.5, np.float32), sh=rng.normal(size=(n, 4, 3)).astype(np.float32),
                  features=rng.normal(size=(n, 2)).astype(np.float32), extra={"label": np.arange(n, dtype=np.uint8)})
    write_gaussians(folder / "seed.ply", g)
    out.append((folder / "seed.ply").read_bytes())
    out.append(compressed_file(g, colour_ranges=True))
    return out


WORDS = [b"0", b"1", b"-1", b"3", b"255", b"1000000000000", b"99999999999999999999", b"nan", b"inf", b"1e39",
         b"uchar", b"double", b"list uchar int", b"list uint uint", b"f_rest_1000000000", b"semantic_10000000000",
         b"f_rest_00", b"packed_position", b"chunk", b"vertex", b"sh", b"face", b"ascii", b"binary_big_endian",
         b"end_header", b"property float x", b"element vertex 2", b"\xff\xfe", b"\x00"]


def mutate(blob: bytes, rng: np.random.Generator) -> bytes:
    """One or two random edits: flipped or replaced bytes, a token of the header swapped for a hostile word,
    a line repeated or dropped, a cut, bytes inserted."""
    b = bytearray(blob)
    for _ in range(rng.integers(1, 3)):
        kind = rng.integers(7)
        end = b.find(b"end_header")
        if kind == 0 and b:
            for i in rng.integers(0, len(b), rng.integers(1, 8)):
                b[i] ^= 1 << rng.integers(8)
        elif kind == 1 and end > 0:
            tokens = [m.span() for m in re.finditer(rb"[^\s]+", bytes(b[:end]))]
            s, e = tokens[rng.integers(len(tokens))]
            b[s:e] = WORDS[rng.integers(len(WORDS))]
        elif kind == 2 and end > 0:
            lines = bytes(b[:end]).split(b"\n")
            i = rng.integers(1, len(lines))
            lines.insert(i, lines[i]) if rng.random() < 0.5 else lines.pop(i)
            b[:end] = b"\n".join(lines)
        elif kind == 3 and b:
            del b[rng.integers(len(b)):]
        elif kind == 4:
            i = rng.integers(len(b) + 1)
            b[i:i] = rng.integers(0, 256, rng.integers(1, 16), dtype=np.uint8).tobytes()
        elif kind == 5 and end > 0 and len(b) > end + 16:
            i = rng.integers(end + 11, len(b) - 4)
            b[i:i + 4] = np.array([[np.nan, np.inf, 1e30, -1.0][rng.integers(4)]], "<f4").tobytes()
        elif kind == 6 and end > 0:
            digits = [m.span() for m in re.finditer(rb"\d+", bytes(b[:end]))]
            if digits:
                s, e = digits[rng.integers(len(digits))]
                b[s:e] = str(int(rng.choice([0, 1, 2, 7, 256, 257, 10 ** 9, 10 ** 12, 10 ** 17]))).encode()
    return bytes(b)


def test_fuzzed_files_end_in_gaussians_or_the_projects_own_errors(tmp_path):
    rng = np.random.default_rng(18)
    start = seeds(tmp_path)
    (tmp_path / "mutated").mkdir()
    for i in range(FUZZ_COUNT):
        (tmp_path / "mutated" / f"{i:05d}.ply").write_bytes(mutate(start[i % len(start)], rng))
    results = read_in_child(tmp_path / "mutated")
    assert len(results) == 2 * FUZZ_COUNT
    unexpected = [r for r in results if r["outcome"] not in ("ok", "CipherError")]
    assert not unexpected, unexpected[:5]
    assert max(r["peak"] for r in results) < PEAK_LIMIT
    outcomes = [r["outcome"] for r in results[::2]]
    assert 0.02 < outcomes.count("ok") / FUZZ_COUNT < 0.98  # the mutations reach past the first check, and fail


if __name__ == "__main__":
    read_each(Path(sys.argv[1]))
