#!/usr/bin/env python3
"""Read ductmix's particle files back with independent readers and print
what they hold: VTK's own XML PolyData reader for every `.vtp` of a
`.pvd` collection (points, vertex cells, point-data arrays), and a plain
parser of LAMMPS `dump custom` text (what OVITO reads).

    python3 tests/readers/read_particles.py RUN_DIR
    python3 tests/readers/read_particles.py --fields fields.vtk   (the duct flow)

Prints one JSON object; exits 1 when a file cannot be read or is
inconsistent (cells != points, arrays of the wrong length)."""
import json
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import vtk
from vtk.util.numpy_support import vtk_to_numpy


def read_vtp(path):
    r = vtk.vtkXMLPolyDataReader()
    r.SetFileName(str(path))
    r.Update()
    if r.GetErrorCode() != 0:
        raise SystemExit(f"{path}: VTK reader error {r.GetErrorCode()}")
    pd = r.GetOutput()
    n = pd.GetNumberOfPoints()
    arrays = {}
    for i in range(pd.GetPointData().GetNumberOfArrays()):
        a = pd.GetPointData().GetArray(i)
        if a.GetNumberOfTuples() != n:
            raise SystemExit(f"{path}: array {a.GetName()} has {a.GetNumberOfTuples()} tuples, {n} points")
        arrays[a.GetName()] = a.GetNumberOfComponents()
    pts = vtk_to_numpy(pd.GetPoints().GetData()) if n else None
    ids = vtk_to_numpy(pd.GetPointData().GetArray("id")) if n else None
    time = pd.GetFieldData().GetArray("TimeValue")
    return {
        "points": n,
        "verts": pd.GetNumberOfVerts(),
        "cells": pd.GetNumberOfCells(),
        "arrays": arrays,
        "time": time.GetValue(0) if time else None,
        "x_max": float(pts[:, 0].max()) if n else None,
        "first_id": int(ids[0]) if n else None,
    }


def read_dump(path):
    lines = Path(path).read_text().splitlines()
    i = lines.index("ITEM: NUMBER OF ATOMS")
    n = int(lines[i + 1])
    j = next(k for k, l in enumerate(lines) if l.startswith("ITEM: ATOMS"))
    cols = lines[j].split()[2:]
    rows = [l.split() for l in lines[j + 1:] if l.strip()]
    if len(rows) != n or any(len(r) != len(cols) for r in rows):
        raise SystemExit(f"{path}: {len(rows)} atom lines for {n} atoms")
    return {"atoms": n, "columns": cols, "timestep": int(lines[lines.index("ITEM: TIMESTEP") + 1])}


def read_fields(path):
    r = vtk.vtkRectilinearGridReader()
    r.SetFileName(str(path))
    r.ReadAllScalarsOn()
    r.ReadAllVectorsOn()
    r.Update()
    g = r.GetOutput()
    cd = g.GetCellData()
    arrays = {cd.GetArray(i).GetName(): cd.GetArray(i).GetNumberOfComponents()
              for i in range(cd.GetNumberOfArrays())}
    for i in range(cd.GetNumberOfArrays()):
        a = cd.GetArray(i)
        if a.GetNumberOfTuples() != g.GetNumberOfCells():
            raise SystemExit(f"{path}: {a.GetName()} has {a.GetNumberOfTuples()} tuples, {g.GetNumberOfCells()} cells")
    u = vtk_to_numpy(cd.GetArray("velocity"))
    return {"cells": g.GetNumberOfCells(), "dimensions": list(g.GetDimensions()),
            "arrays": arrays, "u_max": float(u[:, 0].max()), "v_max": float(abs(u[:, 1:]).max())}


def main(run):
    run = Path(run)
    pvd = ET.parse(run / "particles.pvd").getroot()
    sets = [(float(d.get("timestep")), d.get("file")) for d in pvd.iter("DataSet")]
    out = {"pvd_datasets": len(sets), "vtp": {}, "dump": {}}
    for t, f in sets:
        v = read_vtp(run / f)
        if v["verts"] != v["points"]:
            raise SystemExit(f"{f}: {v['verts']} vertex cells for {v['points']} points")
        if v["time"] is None or abs(v["time"] - t) > 1e-12 * max(abs(t), 1e-300):
            raise SystemExit(f"{f}: TimeValue {v['time']} differs from the collection's {t}")
        out["vtp"][f] = v
    for f in sorted(run.glob("particles_*.lammpstrj")):
        out["dump"][f.name] = read_dump(f)
    print(json.dumps(out, indent=1, sort_keys=True))


if __name__ == "__main__":
    if sys.argv[1] == "--fields":
        print(json.dumps(read_fields(sys.argv[2]), indent=1, sort_keys=True))
    else:
        main(sys.argv[1])
