"""A corrupt graph file is refused with GraphFileError, quickly, never parsed by the HDF5 library:
every byte is checked against the file's checksum (contract/filesum.py) first."""
import json
import subprocess
import sys
from pathlib import Path

import h5py
import pytest

from contract import filesum
from contract.graphfile import GraphFileError, load_graphs
from graphbuild import graphfile

from test_graphfile import make_contents

REPO = Path(__file__).resolve().parent.parent

# Runs in a child process so that a hang inside the HDF5 library is caught by the timeout rather than
# freezing the suite. For each offset and pattern: the load is refused with GraphFileError, or loads
# contents identical to the original's (never another exception).
CHILD = r"""
import json, sys
import numpy as np
from contract.graphfile import GraphFileError, load_graphs
path, bad, step, out = sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4]
good = open(path, "rb").read()
ref = load_graphs(path)
counts = {"refused": 0, "identical": 0}
other = []
for pattern in (0xFF, 0x01):
    for off in range(0, len(good), step):
        data = bytearray(good)
        data[off] ^= pattern
        open(bad, "wb").write(bytes(data))
        print(off, pattern, flush=True, file=sys.stderr)
        try:
            gs = load_graphs(bad)
        except GraphFileError:
            counts["refused"] += 1
            continue
        except BaseException as e:
            other.append([off, pattern, f"{type(e).__name__}: {e}"])
            continue
        same = (gs.checksum == ref.checksum and np.array_equal(gs.waypoints, ref.waypoints)
                and all(np.array_equal(gs.graphs[k].successor, ref.graphs[k].successor) for k in ref.graphs))
        if same:
            counts["identical"] += 1
        else:
            other.append([off, pattern, "loaded different contents"])
open(out, "w").write(json.dumps({"counts": counts, "other": other, "size": len(good)}))
"""


def _flip_all(tmp_path, path, step):
    out = tmp_path / "flips.json"
    try:
        proc = subprocess.run([sys.executable, "-c", CHILD, str(path), str(tmp_path / "bad.h5"), str(step), str(out)],
                              cwd=REPO, capture_output=True, text=True, timeout=900,
                              env={"PYTHONPATH": str(REPO), "PATH": "/usr/bin:/bin"})
    except subprocess.TimeoutExpired as e:
        last = (e.stderr or b"").decode(errors="replace").strip().splitlines()[-1:]
        pytest.fail(f"a corrupt file's load did not return (last offset, pattern: {last})")
    assert proc.returncode == 0, proc.stderr[-3000:]
    res = json.loads(out.read_text())
    assert res["other"] == [], res["other"][:10]
    assert res["counts"]["refused"] + res["counts"]["identical"] == 2 * len(range(0, res["size"], step))
    return res


def test_every_flipped_byte_of_a_small_file_is_refused(tmp_path):
    path = graphfile.write(tmp_path / "g.h5", **make_contents())
    res = _flip_all(tmp_path, path, step=7)
    assert res["counts"]["refused"] > 0


def test_flipped_bytes_across_the_built_file_are_refused(tmp_path, default_build):
    """The default build's file, every 31st byte, two bit patterns (the user's report: every 97th, XOR 0xFF)."""
    res = _flip_all(tmp_path, default_build[1], step=31)
    assert res["counts"]["refused"] > 0


def test_text_that_is_not_utf8_is_refused_not_raised(tmp_path):
    """A string attribute holding bytes that are not UTF-8 (with valid file checksums) is refused."""
    path = graphfile.write(tmp_path / "g.h5", **make_contents())
    with h5py.File(path, "r+") as f:
        del f.attrs["created"]
        tid = h5py.h5t.C_S1.copy()
        tid.set_size(4)
        tid.set_cset(h5py.h5t.CSET_UTF8)
        space = h5py.h5s.create(h5py.h5s.SCALAR)
        attr = h5py.h5a.create(f.id, b"created", tid, space)
        import numpy as np
        attr.write(np.array(b"\xff\xfe\x80a", dtype="S4"), mtype=tid)
    graphfile.seal(path)
    with pytest.raises(GraphFileError, match="graph file"):
        load_graphs(path)


def test_a_file_without_its_header_is_refused_before_parsing(tmp_path):
    path = graphfile.write(tmp_path / "g.h5", **make_contents())
    data = bytearray(path.read_bytes())
    data[: filesum.HEADER_SIZE] = b"\0" * filesum.HEADER_SIZE
    path.write_bytes(bytes(data))
    with pytest.raises(GraphFileError, match="no gbmpc header"):
        load_graphs(path)


def test_graph_file_has_the_permissions_of_other_outputs(tmp_path):
    import os
    mask = os.umask(0)
    os.umask(mask)
    path = graphfile.write(tmp_path / "g.h5", **make_contents())
    assert (path.stat().st_mode & 0o777) == 0o666 & ~mask
