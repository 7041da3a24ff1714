"""shapemend restore for MeshLab users, through pymeshlab (PyPI: `pip install pymeshlab`).

    python3 meshlab_restore.py MODEL.smm BROKEN_MESH OUT_MESH [--up x|y|z] [--check]
        [--iterations N] [--ttt N] [--resolution N] [--samples N]

Loads the broken part with MeshLab's readers (any format MeshLab reads), restores it with the
library (through the ctypes core of freecad_macro.py, which must sit beside this file), adds the
restoration to the same MeshSet as a new mesh and saves it with MeshLab's writers (any format
MeshLab writes). `--up` names the mesh's up axis (default y). With `--check` the result must pass
MeshLab's own topology measures — one connected component, two-manifold, no boundary edges, no
self-intersecting faces — or the script exits 1. The library is found through SHAPEMEND_LIBRARY
or the system's library search path. In a pymeshlab session, call
`restore_current_mesh(mesh_set, model_path, up_axis=1)` instead.
"""

import os
import sys

import numpy
import pymeshlab

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import freecad_macro  # noqa: E402  (the FreeCAD-free ctypes core)

UP_AXES = {"x": 0, "y": 1, "z": 2}


def restore_current_mesh(mesh_set, model_path, library=None, progress=None, **settings):
    """Restores the current mesh of `mesh_set`, adds the restoration as a new current mesh named
    `<name>_restoration` and returns it (a `pymeshlab.Mesh`). `settings` are the integer options
    of freecad_macro.OPTION_KEYS (up_axis: 0 x, 1 y, 2 z) and its float options (clearance,
    ttt_alpha). Raises freecad_macro.ShapemendError on a failed restore (the set is unchanged)."""
    lib = library or freecad_macro.load_library()
    source = mesh_set.current_mesh()
    int_settings, float_settings = freecad_macro.split_settings(settings)
    points, facets = freecad_macro.restore(
        lib,
        model_path,
        source.vertex_matrix().tolist(),
        source.face_matrix().tolist(),
        settings=int_settings,
        float_settings=float_settings,
        progress=progress,
    )
    restoration = pymeshlab.Mesh(
        vertex_matrix=numpy.asarray(points, dtype=numpy.float64),
        face_matrix=numpy.asarray(facets, dtype=numpy.int32),
    )
    name = os.path.splitext(os.path.basename(source.label() or "mesh"))[0]
    mesh_set.add_mesh(restoration, name + "_restoration")
    return restoration


def check_printable(mesh_set):
    """MeshLab's verdict on the current mesh: a list of failed checks (empty when printable)."""
    measures = mesh_set.get_topological_measures()
    failures = []
    if measures["connected_components_number"] != 1:
        failures.append(f"{measures['connected_components_number']} connected components")
    if not measures["is_mesh_two_manifold"]:
        failures.append(
            f"not two-manifold ({measures['non_two_manifold_edges']} edges, "
            f"{measures['non_two_manifold_vertices']} vertices)"
        )
    if measures["boundary_edges"]:
        failures.append(f"{measures['boundary_edges']} boundary edges")
    mesh_set.compute_selection_by_self_intersections_per_face()
    crossing = mesh_set.current_mesh().selected_face_number()
    mesh_set.set_selection_none()
    if crossing:
        failures.append(f"{crossing} self-intersecting faces")
    return failures, measures


def main(argv):
    """Restores a mesh file and saves the restoration, both through MeshLab."""
    if len(argv) < 4:
        print(__doc__, file=sys.stderr)
        return 2
    model_path, mesh_path, out_path = argv[1:4]
    flags = {"--iterations": "iterations", "--ttt": "ttt", "--resolution": "resolution",
             "--samples": "samples", "--threads": "threads"}
    settings = {"up_axis": UP_AXES["y"]}
    check = False
    rest = argv[4:]
    while rest:
        flag = rest.pop(0)
        if flag == "--check":
            check = True
        elif flag == "--up" and rest and rest[0] in UP_AXES:
            settings["up_axis"] = UP_AXES[rest.pop(0)]
        elif flag in flags and rest:
            settings[flags[flag]] = int(rest.pop(0))
        else:
            print(f"bad flag {flag}", file=sys.stderr)
            return 2
    mesh_set = pymeshlab.MeshSet()
    mesh_set.load_new_mesh(mesh_path)
    source = mesh_set.current_mesh()
    print(f"{mesh_path}: {source.vertex_number()} vertices, {source.face_number()} faces (MeshLab)")
    try:
        restore_current_mesh(mesh_set, model_path, progress=freecad_macro.text_progress, **settings)
    except freecad_macro.ShapemendError as e:
        print(f"\nerror: {e}", file=sys.stderr)
        return 1
    result = mesh_set.current_mesh()
    print(f"restoration: {result.vertex_number()} vertices, {result.face_number()} faces")
    if check:
        failures, measures = check_printable(mesh_set)
        if failures:
            print("FAILED: " + "; ".join(failures), file=sys.stderr)
            return 1
        print(f"ok: one component, two-manifold, closed, no self-intersections (genus {measures['genus']})")
    mesh_set.save_current_mesh(out_path)
    print(f"wrote {out_path}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
