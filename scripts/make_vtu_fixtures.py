#!/usr/bin/env python3
"""Writes tests/fixtures/vtu/: small VTK XML particle files written by the VTK library itself.

Every encoding the XML writers offer: ascii, inline base64 ("binary"), appended raw and
appended base64, each without and with zlib compression, with UInt32 and UInt64 block
headers, little- and big-endian; Float32 and Float64 points; UnstructuredGrid (.vtu, one
VTK_VERTEX cell per point) and PolyData (.vtp, one vertex per point).

The values follow a fixed formula (no random numbers), so the Rust tests can recompute them
exactly (IEEE-754 products and quotients round the same everywhere):

    x_i = 0.1 * i - 2.5,  y_i = 0.37 * ((7 * i) % 11),  z_i = 1 / (i + 1)
    velocity_i = (0.01 * i, -0.5, 0.25 * (i % 4))
    id_i = 1000 + 3 * i
    density_i = 1000 + i        (a point-data array the reader must skip)

computed in float64, then cast to the array's type (float32 rounds to nearest). A
`expected.json` sidecar records, per file, what was written (point count, types, first and
last point, sums) so a reader can be checked without this script.

Usage (the script is not needed at test time; the files are committed):

    python3 -m venv /tmp/vtuvenv && /tmp/vtuvenv/bin/pip install vtk numpy
    /tmp/vtuvenv/bin/python scripts/make_vtu_fixtures.py tests/fixtures/vtu
"""

import json
import os
import sys

import numpy as np
from vtkmodules.vtkCommonCore import vtkPoints, vtkVersion
from vtkmodules.vtkCommonDataModel import VTK_VERTEX, vtkCellArray, vtkPolyData, vtkUnstructuredGrid
from vtkmodules.vtkIOXML import vtkXMLPolyDataWriter, vtkXMLUnstructuredGridWriter
from vtkmodules.util.numpy_support import numpy_to_vtk

N = 40


def values(n, n0=0):
    i = np.arange(n0, n0 + n, dtype=np.float64)
    ii = np.arange(n0, n0 + n, dtype=np.int64)
    pos = np.stack([0.1 * i - 2.5, 0.37 * ((7 * ii) % 11), 1.0 / (i + 1.0)], axis=1)
    vel = np.stack([0.01 * i, np.full(n, -0.5), 0.25 * (ii % 4)], axis=1)
    ids = 1000 + 3 * ii
    density = 1000.0 + i
    return pos, vel, ids, density


def dataset(kind, n, point_type, vel_type, id_type, vel_name, with_data, n0=0):
    pos, vel, ids, density = values(n, n0)
    points = vtkPoints()
    points.SetData(numpy_to_vtk(pos.astype(point_type), deep=True))
    if kind == "vtu":
        d = vtkUnstructuredGrid()
        d.SetPoints(points)
        d.Allocate(n)
        for k in range(n):
            d.InsertNextCell(VTK_VERTEX, 1, [k])
    else:
        d = vtkPolyData()
        d.SetPoints(points)
        verts = vtkCellArray()
        for k in range(n):
            verts.InsertNextCell(1)
            verts.InsertCellPoint(k)
        d.SetVerts(verts)
    if with_data:
        pd = d.GetPointData()
        a = numpy_to_vtk(density.astype(np.float32), deep=True)
        a.SetName("density")
        pd.AddArray(a)
        a = numpy_to_vtk(vel.astype(vel_type), deep=True)
        a.SetName(vel_name)
        pd.AddArray(a)
        a = numpy_to_vtk(ids.astype(id_type), deep=True)
        a.SetName("id")
        pd.AddArray(a)
    return d, pos.astype(point_type), vel.astype(vel_type), ids


def write(path, kind, d, mode, zlib, header64, big_endian, block_size=None):
    w = vtkXMLUnstructuredGridWriter() if kind == "vtu" else vtkXMLPolyDataWriter()
    w.SetFileName(path)
    w.SetInputData(d)
    if mode == "ascii":
        w.SetDataModeToAscii()
    elif mode == "binary":
        w.SetDataModeToBinary()
    else:
        w.SetDataModeToAppended()
        w.SetEncodeAppendedData(1 if mode == "appended_base64" else 0)
    if zlib:
        w.SetCompressorTypeToZLib()
    else:
        w.SetCompressorTypeToNone()
    if block_size:
        w.SetBlockSize(block_size)
    if header64:
        w.SetHeaderTypeToUInt64()
    else:
        w.SetHeaderTypeToUInt32()
    if big_endian:
        w.SetByteOrderToBigEndian()
    else:
        w.SetByteOrderToLittleEndian()
    if w.Write() != 1:
        raise SystemExit(f"vtk failed to write {path}")


def type_name(t):
    return {np.float32: "Float32", np.float64: "Float64", np.int32: "Int32",
            np.int64: "Int64", np.uint32: "UInt32", np.uint64: "UInt64"}[t]


def main():
    out = sys.argv[1] if len(sys.argv) > 1 else "tests/fixtures/vtu"
    os.makedirs(out, exist_ok=True)
    expected = {"vtk_version": vtkVersion.GetVTKVersion(), "formula": " ".join(__doc__.split("\n\n")[3].split()), "files": {}}

    def record(name, n, pos, vel, ids, with_data, point_type, vel_type, id_type, vel_name):
        p = pos.astype(np.float64)
        e = {"points": n, "point_type": type_name(point_type)}
        if n:
            e["first"] = p[0].tolist()
            e["last"] = p[-1].tolist()
            e["sum"] = p.sum(axis=0).tolist()
        if with_data:
            e["velocity_name"] = vel_name
            e["velocity_type"] = type_name(vel_type)
            e["id_type"] = type_name(id_type)
            e["velocity_sum"] = vel.astype(np.float64).sum(axis=0).tolist()
            e["id_sum"] = int(ids.sum())
        expected["files"][name] = e

    variants = []
    # Every encoding of the UnstructuredGrid writer, float32 points, velocity, id.
    variants.append(("ascii", False, False, False))
    for mode in ["binary", "appended_raw", "appended_base64"]:
        for zlib in [False, True]:
            for header64 in [False, True]:
                for big in [False, True]:
                    variants.append((mode, zlib, header64, big))
    id_types = [np.int64, np.int32, np.uint32, np.uint64]
    for k, (mode, zlib, header64, big) in enumerate(variants):
        name = mode + ("_zlib" if zlib else "") + ("_h64" if header64 else "") + ("_be" if big else "") + ".vtu"
        id_type = id_types[k % len(id_types)]
        d, pos, vel, ids = dataset("vtu", N, np.float32, np.float32, id_type, "velocity", True)
        # zlib with 256-byte blocks: several blocks per array, a partial last one.
        write(os.path.join(out, name), "vtu", d, mode, zlib, header64, big, 256 if zlib else None)
        record(name, N, pos, vel, ids, True, np.float32, np.float32, id_type, "velocity")

    # Float64 points and velocity; PolyData; positions only; no points; a velocity named "v".
    extra = [
        ("f64_binary_zlib.vtu", "vtu", N, np.float64, np.float64, np.int64, "velocity", True, "binary", True, False, False),
        ("f64_appended_raw_be.vtu", "vtu", N, np.float64, np.float64, np.int64, "Velocity", True, "appended_raw", False, True, True),
        ("polydata_ascii.vtp", "vtp", N, np.float32, np.float32, np.int64, "v", True, "ascii", False, False, False),
        ("polydata_binary_zlib.vtp", "vtp", N, np.float32, np.float64, np.int32, "vel", True, "binary", True, False, False),
        ("polydata_appended_raw.vtp", "vtp", N, np.float64, np.float32, np.int64, "velocity", True, "appended_raw", False, False, False),
        ("positions_only_binary.vtp", "vtp", N, np.float32, np.float32, np.int64, "velocity", False, "binary", False, False, False),
        ("empty_binary.vtu", "vtu", 0, np.float32, np.float32, np.int64, "velocity", True, "binary", False, False, False),
        ("empty_binary_zlib.vtu", "vtu", 0, np.float32, np.float32, np.int64, "velocity", True, "binary", True, False, False),
    ]
    for (name, kind, n, pt, vt, it, vname, with_data, mode, zlib, header64, big) in extra:
        d, pos, vel, ids = dataset(kind, n, pt, vt, it, vname, with_data)
        write(os.path.join(out, name), kind, d, mode, zlib, header64, big)
        record(name, n, pos, vel, ids, with_data, pt, vt, it, vname)

    # Two pieces: the writer asked for 2 pieces of a dataset that cannot be split writes the
    # whole dataset into each piece (so a reader that appends pieces sees every point twice).
    n2 = 8
    d, pos, vel, ids = dataset("vtu", n2, np.float32, np.float32, np.int64, "velocity", True)
    w = vtkXMLUnstructuredGridWriter()
    w.SetFileName(os.path.join(out, "two_pieces_ascii.vtu"))
    w.SetInputData(d)
    w.SetNumberOfPieces(2)
    w.SetDataModeToAscii()
    if w.Write() != 1:
        raise SystemExit("vtk failed to write two_pieces_ascii.vtu")
    record("two_pieces_ascii.vtu", 2 * n2, np.concatenate([pos, pos]), np.concatenate([vel, vel]),
           np.concatenate([ids, ids]), True, np.float32, np.float32, np.int64, "velocity")

    with open(os.path.join(out, "expected.json"), "w") as f:
        f.write("{\n")
        f.write(f' "vtk_version": {json.dumps(expected["vtk_version"])},\n')
        f.write(f' "formula": {json.dumps(expected["formula"])},\n')
        f.write(' "files": {\n')
        items = sorted(expected["files"].items())
        for k, (name, e) in enumerate(items):
            comma = "," if k + 1 < len(items) else ""
            f.write(f"  {json.dumps(name)}: {json.dumps(e, sort_keys=True)}{comma}\n")
        f.write(" }\n}\n")


if __name__ == "__main__":
    main()
