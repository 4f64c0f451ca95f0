"""Fuzzing the files warpvh reads besides volumes and TFs: target distributions (`warpvh.target.read_target`,
`warpvh optimize --target`) and histogram files (`warpvh.histogram_io`): exact round trips, and malformed,
truncated or edited files refused with one line that names the file."""

from __future__ import annotations

import io
import json
import zipfile

import numpy as np
import pytest
from warpvh.data_gen import make

import warpvh
import warpvh.target
from warpvh.engine import VisibilityHistogram
from warpvh.histogram_io import HistogramFormatError, read_histogram, to_jsonable, write_histogram
from warpvh.target import read_target, target_distribution

# --- target distributions --------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "name, data, weights",
    [("bom.csv", "\ufeff1\n2\n3\n", [1, 2, 3]), ("bomhead.csv", "\ufeffweight\n1\n2\n", [1, 2]),
     ("bom.json", "\ufeff[1, 2, 3]", [1, 2, 3]), ("crlf.csv", "w\r\n1\r\n2\r\n3\r\n", [1, 2, 3]),
     ("cr.csv", "1\r2\r3\r", [1, 2, 3]), ("row-crlf.csv", "1,2,3\r\n", [1, 2, 3]),
     ("blank.csv", "\n\n1\n\n 2 \n\n", [1, 2]), ("crlf.json", "[1,\r\n2]\r\n", [1, 2])],
)  # fmt: skip
def test_target_text_files_that_read(tmp_path, name, data, weights):
    """A byte-order mark (Excel's "CSV UTF-8") is not a header: the first weight was dropped without a word."""
    (tmp_path / name).write_bytes(data.encode())
    np.testing.assert_array_equal(read_target(tmp_path / name), weights)


def _npz_bytes():
    buf = io.BytesIO()
    np.savez(buf, a=np.ones(3))
    return buf.getvalue()


BAD_TARGETS = {
    "empty.csv": (b"", "expected CSV numbers"), "empty.json": (b"", "not valid JSON"),
    "one.csv": (b"1\n", "between 2"), "one.json": (b"[1]", "between 2"), "none.json": (b"[]", "between 2"),
    "neg.csv": (b"1\n-1\n", ">= 0"), "nan.csv": (b"1\nnan\n", "finite"), "inf.json": (b"[1, Infinity]", "finite"),
    "zeros.csv": (b"0\n0\n0\n", "all 0"), "zeros.json": (b"[0, 0.0]", "all 0"), "words.csv": (b"a\nb\n", "numbers"),
    "strings.json": (b'["1", "2"]', "list of numbers"), "bools.json": (b"[true, false]", "list of numbers"),
    "trailing.csv": (b"1,2,3,\n", "numbers"), "trailing.json": (b"[1, 2, 3,]", "not valid JSON"),
    "hugeint.json": (b"[1, 1" + b"0" * 400 + b"]", "float64 range"), "big.json": (b"[1, 1e400]", "finite"),
    "latin1.csv": (b"w\xe9ight\n1\n2\n", "not UTF-8"), "binary.csv": (b"\x00\x01\xff", "not UTF-8"),
    "longfield.csv": (b"1\n" + b"0" * 200000 + b"1\n2\n", "field larger"), "table.csv": (b"1,2\n3,4\n", "one column"),
    "deep.json": (b"[" * 100000 + b"]" * 100000, "nested too deeply"), "object.json": (b'{"w": [1, 2]}', "list"),
    "zip.npy": (_npz_bytes(), ".npz (zip) archive"), "text.npy": (b"not numpy", "not a NumPy"),
    "empty.npy": (b"", "not a NumPy"), "many.csv": ("\n".join(["1"] * 70000).encode(), "between 2"),
}  # fmt: skip


@pytest.mark.parametrize("name", BAD_TARGETS)
def test_bad_target_files_name_the_file(tmp_path, name):
    data, words = BAD_TARGETS[name]
    (tmp_path / name).write_bytes(data)
    with pytest.raises(ValueError) as e:
        read_target(tmp_path / name)
    msg = str(e.value)
    assert msg.startswith(f"{name}: ") and words in msg and "\n" not in msg and len(msg) < 300


def test_bad_target_arrays_name_the_file(tmp_path):
    for name, a, words in [("n.npy", np.array([1.0, -2.0]), ">= 0"), ("z.npy", np.zeros(4), "all 0"),
                           ("o.npy", np.ones(1), "between 2"), ("f.npy", np.array([1, np.nan]), "finite")]:  # fmt: skip
        np.save(tmp_path / name, a)
        with pytest.raises(ValueError, match=f"^{name}: .*{words}"):
            read_target(tmp_path / name)


def test_a_huge_target_file_is_refused_unread(tmp_path):
    path = tmp_path / "huge.csv"
    with open(path, "wb") as fh:  # sparse: no disk space
        fh.truncate((64 << 20) + 1)
    assert warpvh.target.MAX_TARGET_FILE_BYTES == 64 << 20
    with pytest.raises(ValueError, match=r"^huge\.csv: 64 MiB is too big for a target file"):
        read_target(path)


def test_target_weights_near_the_float64_maximum():
    """Their sum overflowed: q = w / inf was all 0, a target that aims at nothing, accepted."""
    np.testing.assert_array_equal(target_distribution([1e308, 1e308]), [0.5, 0.5])
    q = target_distribution([1.7e308, 1.7e308, 0.0, 1.7e308])
    assert np.isfinite(q).all() and q.sum() == pytest.approx(1.0) and q[2] == 0
    with pytest.raises(ValueError, match="finite"):  # was OverflowError: int too large to convert to float
        target_distribution([10**400, 1])
    w = np.array([0.0, 1.0, 2.5, 1e-3, 7.0])
    np.testing.assert_array_equal(target_distribution(w), w / w.sum())  # ordinary weights: unchanged bits


def test_cli_bad_target_files_are_one_line_errors_naming_the_file(tmp_path):
    """Were tracebacks' last lines ('OverflowError: ...', 'AttributeError: NpzFile ...', '_csv.Error'), exit 1,
    or named no file ('target must have between 2 and 65536 bins, got 1')."""
    from click.testing import CliRunner
    from warpvh.cli.main import cli

    np.save(tmp_path / "v.npy", make("slab", 8))
    for name in ("hugeint.json", "zip.npy", "longfield.csv", "one.csv", "latin1.csv", "deep.json"):
        (tmp_path / name).write_bytes(BAD_TARGETS[name][0])
        r = CliRunner().invoke(cli, ["optimize", str(tmp_path / "v.npy"), "-t", "gaussians-4", "-o",
                                     str(tmp_path / "o.json"), "--target", str(tmp_path / name)])  # fmt: skip
        lines = [line for line in r.stderr.splitlines() if line.strip() and not line.startswith("Warp CUDA")]
        assert r.exit_code == 2, r.output
        assert lines[-1].startswith(f"Error: Invalid value for '--target': {name}: ") and "Traceback" not in r.output
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith("o")) == ["one.csv"]


# --- histogram files -------------------------------------------------------------------------------------------

#: Values whose float64 bits a text format could lose: denormals, -0, thirds, the extremes, 2^-1074.
AWKWARD = np.array([0.0, -0.0, 5e-324, 1 / 3, 2 / 3, 1e-307, 1.7976931348623157e308, 2.2250738585072014e-308,
                    0.1, 1 - 2**-53, 123456789.123456789, 1e-300])  # fmt: skip


def _histogram(nb=12, gb=5, two_d=True, settings=None):
    rng = np.random.default_rng(0)
    vh = AWKWARD[:nb] if nb <= AWKWARD.size else rng.random(nb)
    return VisibilityHistogram(
        vh=vh, vh2d=rng.random((nb, gb)) / 3 if two_d else None, data_hist=rng.integers(0, 2**53, nb).astype(float),
        data_hist2d=rng.random((nb, gb)) * 1e-310 if two_d else None,
        value_edges=np.linspace(-1024.0, 3071.0, nb + 1) + 1e-9, gradient_edges=np.linspace(0, 1 / 7, gb + 1) if two_d
        else None, rays_hit=2**62 + 1, exit_transmittance=0.1 + 0.2, dropped_visibility=5e-324,
        settings=settings if settings is not None else
        {"bins": nb, "gradient_bins": gb if two_d else None, "step": 0.1, "rays": (3, 4), "name": "tête ✓",
         "camera": {"eye": [1 / 3, -0.0, 1e300]}, "big": 2**70, "flag": True, "nothing": None},
    )  # fmt: skip


def _bits(a):
    return np.asarray(a, np.float64).view(np.int64)


@pytest.mark.parametrize("ext", [".npz", ".json", ".csv"])
@pytest.mark.parametrize("two_d", [True, False])
def test_round_trip_is_exact(tmp_path, ext, two_d):
    h = _histogram(two_d=two_d)
    extra = {"volume_path": "/data/tête.nrrd", "f32": np.float32(0.1), "i64": np.int64(-(2**63)), "t": (1, (2, 3))}
    back = read_histogram(write_histogram(h, tmp_path / f"h{ext}", meta=extra))
    keys = ["vh", "data_hist", "value_edges"] + (["vh2d", "data_hist2d", "gradient_edges"] if two_d else [])
    if ext == ".csv":  # 1D only
        assert not {"vh2d", "data_hist2d", "gradient_edges"} & set(back)
        keys = keys[:3]
    assert set(back) == {"meta", *keys}
    for k in keys:
        assert back[k].dtype == np.float64 and back[k].shape == np.shape(getattr(h, k))
        np.testing.assert_array_equal(_bits(back[k]), _bits(getattr(h, k)), err_msg=k)
    meta = back["meta"]
    assert meta["format"] == "warpvh-visibility-histogram" and meta["version"] == 1
    assert meta["rays_hit"] == 2**62 + 1 and meta["exit_transmittance"] == 0.1 + 0.2
    assert meta["dropped_visibility"] == 5e-324 and meta["big"] == 2**70
    for k, v in {**h.settings, **extra}.items():
        assert meta[k] == to_jsonable(v), k
    assert meta["f32"] == float(np.float32(0.1)) and meta["name"] == "tête ✓"


@pytest.mark.parametrize("ext", [".npz", ".json", ".csv"])
def test_an_engine_histogram_round_trips(tmp_path, ext):
    vol = warpvh.Volume(make("head_phantom", 10))
    tf = warpvh.gaussians([(0.3, 0.3, 0.05), (0.6, 0.6, 0.05)])
    h = warpvh.visibility_histogram(vol, tf, warpvh.Camera(azimuth=30), rays=6, bins=13, gradient_bins=4, device="cpu")
    back = read_histogram(write_histogram(h, tmp_path / f"h{ext}"))
    for k in ("vh", "data_hist", "value_edges") + (("vh2d", "data_hist2d", "gradient_edges") if ext != ".csv" else ()):
        np.testing.assert_array_equal(_bits(back[k]), _bits(getattr(h, k)), err_msg=k)
    assert back["meta"]["bins"] == 13 and back["meta"]["camera"] == to_jsonable(h.settings["camera"])


@pytest.mark.parametrize("ext", [".npz", ".json", ".csv"])
def test_numpy_nan_in_meta_is_written_as_null(tmp_path, ext):
    """np.float64 is a float, but its NaN went out as the bare token NaN, which JSON does not have."""
    extra = {"a": np.float64("nan"), "b": np.float32("inf"), "c": [np.float64("-inf")], "d": float("nan")}
    path = write_histogram(_histogram(), tmp_path / f"h{ext}", meta=extra)
    meta = read_histogram(path)["meta"]
    assert meta["a"] is None and meta["b"] is None and meta["c"] == [None] and meta["d"] is None
    text = {".npz": lambda: str(np.load(path)["meta"]), ".json": path.read_text,
            ".csv": lambda: path.read_text().splitlines()[0][len("# meta: "):]}[ext]()  # fmt: skip

    def strict(token):
        raise AssertionError(f"non-JSON token {token}")

    json.loads(text, parse_constant=strict)
    assert to_jsonable({"x": np.float64("nan"), "y": np.array([np.inf, 1.0])}) == {"x": None, "y": [None, 1.0]}


def _npz(**members):
    buf = io.BytesIO()
    np.savez(buf, **members)
    return buf.getvalue()


def _bad_histograms(tmp_path) -> dict[str, bytes]:
    src = {e: write_histogram(_histogram(), tmp_path / f"src{e}") for e in (".npz", ".json", ".csv")}
    npz, js, cs = (src[e].read_bytes() for e in (".npz", ".json", ".csv"))
    doc, lines = json.loads(js), cs.decode().splitlines(keepends=True)
    meta = json.dumps(doc["meta"])
    arrays = {k: np.asarray(v) for k, v in doc.items() if k != "meta"}
    corrupt = bytearray(npz)
    corrupt[300:360] = b"\xff" * 60

    def dump(**kw):
        return json.dumps({**doc, **kw}).encode()

    def rows(keep):
        return "".join(keep).encode()

    return {
        "half.npz": npz[: len(npz) // 2], "cut.npz": npz[:-10], "zero.npz": b"", "junk.npz": b"PK\x03\x04" + b"\0" * 99,
        "corrupt.npz": bytes(corrupt), "npy.npz": _npz_as_npy(), "nometa.npz": _npz(**arrays),
        "metalist.npz": _npz(meta=np.array("[1]"), **arrays), "metanum.npz": _npz(meta=np.array(5.0), **arrays),
        "short.npz": _npz(meta=np.array(meta), **{**arrays, "vh": arrays["vh"][:-1]}),
        "noedges.npz": _npz(meta=np.array(meta), **{k: v for k, v in arrays.items() if k != "value_edges"}),
        "half2d.npz": _npz(meta=np.array(meta), **{k: v for k, v in arrays.items() if k != "gradient_edges"}),
        "nan.npz": _npz(meta=np.array(meta), **{**arrays, "data_hist": np.full(12, np.nan)}),
        "2dvh.npz": _npz(meta=np.array(meta), **{**arrays, "vh": arrays["vh2d"]}),
        "words.npz": _npz(meta=np.array(meta), **{**arrays, "vh": np.array(["a"] * 12)}),
        "half.json": js[: len(js) // 2], "empty.json": b"", "list.json": b"[1, 2]", "metalist.json": dump(meta=[1]),
        "nulls.json": dump(vh=[None] * 12), "ragged.json": dump(vh2d=[[1.0], [1.0, 2.0]]),
        "nometa.json": dump(meta=None),
        "wrongformat.json": dump(meta={**doc["meta"], "format": "other"}), "newer.json": dump(meta={**doc["meta"],
        "version": 2}), "bins.json": dump(meta={**doc["meta"], "bins": 13}), "vhshort.json": dump(vh=doc["vh"][:-1]),
        "gbins.json": dump(meta={**doc["meta"], "gradient_bins": 4}), "deep.json": b"[" * 100000 + b"]" * 100000,
        "latin1.json": js.replace(b'"bins"', b'"b\xe9ns"'), "vhstr.json": dump(vh="1,2,3"),
        "rows.csv": rows(lines[:8]), "cut.csv": cs[:-30], "header.csv": rows(lines[:2]),
        "metaonly.csv": rows(lines[:1]),
        "empty.csv": b"", "nometa.csv": rows(lines[1:]), "metalist.csv": rows(["# meta: [1]\n", *lines[1:]]),
        "swapped.csv": rows(lines[:3] + lines[4:5] + lines[3:4] + lines[5:]), "extra.csv": rows(lines[:4] + lines[3:]),
        "nan.csv": rows([*lines[:3], lines[3].replace(lines[3].split(",")[3], "nan", 1), *lines[4:]]),
        "gap.csv": rows([*lines[:3], lines[3].replace(lines[3].split(",")[1], "-5000.0", 1), *lines[4:]]),
        "columns.csv": rows([*lines[:1], "bin,lo,hi,vh,a,b,c\n", *lines[2:]]),
        "wide.csv": rows([*lines[:2], lines[2].rstrip("\n") + ",9\n", *lines[3:]]),
        "nul.csv": rows([*lines[:3], "3,\x00\n", *lines[4:]]), "field.csv": cs + b"1" * 200000 + b"\n",
        "words.csv": rows([*lines[:3], lines[3].replace(lines[3].split(",")[3], "lots", 1), *lines[4:]]),
    }  # fmt: skip


def _npz_as_npy():
    buf = io.BytesIO()
    np.save(buf, np.ones(3))
    return buf.getvalue()


def test_malformed_histogram_files_are_refused_in_one_line(tmp_path):
    """Were BadZipFile, zlib.error, EOFError, csv.Error or AttributeError tracebacks, or read back short, with
    NaN for JSON nulls, a 2D histogram without its edges, or bins missing from a cut CSV."""
    bad = _bad_histograms(tmp_path)
    assert all(isinstance(v, bytes) for v in bad.values())
    for name, data in bad.items():
        (tmp_path / name).write_bytes(data)
        with pytest.raises(HistogramFormatError) as e:
            read_histogram(tmp_path / name)
        msg = str(e.value)
        assert msg.startswith(f"{name}: not a warpvh histogram (") and "\n" not in msg, (name, msg)


def test_what_read_refuses_specifically(tmp_path):
    bad = _bad_histograms(tmp_path)
    expect = {"rows.csv": "6 bins where meta records 12", "bins.json": "12 bins where meta records 13",
              "gbins.json": "5 gradient bins where meta records 4", "newer.json": "version 2",
              "half2d.npz": "without the rest of the 2D histogram", "nulls.json": "'vh' is not a list of numbers",
              "swapped.csv": "not numbered 0, 1, 2", "gap.csv": "value_lo is not the value_hi", "nan.csv": "NaN",
              "npy.npz": "a .npy array", "metalist.csv": "meta is a JSON list",
              "vhshort.json": "expected (11,)"}  # fmt: skip
    for name, words in expect.items():
        (tmp_path / name).write_bytes(bad[name])
        with pytest.raises(HistogramFormatError, match=words.replace("(", r"\(").replace(")", r"\)")):
            read_histogram(tmp_path / name)


def test_read_histogram_accepts_what_editors_do_to_text(tmp_path):
    h = _histogram()
    for ext in (".json", ".csv"):
        text = write_histogram(h, tmp_path / f"h{ext}").read_text()
        for name, data in (("bom", "\ufeff" + text), ("crlf", text.replace("\n", "\r\n"))):
            path = tmp_path / f"{name}{ext}"
            path.write_bytes(data.encode())
            np.testing.assert_array_equal(_bits(read_histogram(path)["vh"]), _bits(h.vh))


def test_missing_and_folder_paths(tmp_path):
    with pytest.raises(FileNotFoundError):
        read_histogram(tmp_path / "no.npz")
    (tmp_path / "d.json").mkdir()
    with pytest.raises(FileNotFoundError):
        read_histogram(tmp_path / "d.json")
    (tmp_path / "h.txt").write_text("1")
    with pytest.raises(HistogramFormatError, match="unknown ending"):
        read_histogram(tmp_path / "h.txt")


def test_write_refuses_what_read_would_refuse(tmp_path):
    h = _histogram()
    cases = [
        ({"vh": np.full(12, np.nan)}, "vh holds NaN"),
        ({"value_edges": np.arange(5.0)}, "value_edges"),
        ({"gradient_edges": None}, "without the rest"),
        ({"settings": {"bins": 3}}, "meta records 3"),
    ]
    for bad, words in cases:
        with pytest.raises(ValueError, match=words):
            write_histogram(VisibilityHistogram(**{**h.__dict__, **bad}), tmp_path / "h.npz")
    with pytest.raises(ValueError, match="may not set format"):  # it made a file read_histogram refuses
        write_histogram(h, tmp_path / "h.json", meta={"format": "nrrd"})
    assert list(tmp_path.iterdir()) == []


def test_npz_members_are_plain_arrays(tmp_path):
    path = write_histogram(_histogram(), tmp_path / "h.npz")
    with zipfile.ZipFile(path) as z:
        assert sorted(z.namelist()) == sorted(f"{k}.npy" for k in ("meta", "vh", "vh2d", "data_hist", "data_hist2d",
                                                                     "value_edges", "gradient_edges"))  # fmt: skip
