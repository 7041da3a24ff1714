"""Runs the macro's headless entry inside real FreeCAD and checks the result with FreeCAD's own
mesh analysis. CI runs it as

    SHAPEMEND_LIBRARY=... SHAPEMEND_MODEL=... SHAPEMEND_MESH=fractured.stl [SHAPEMEND_TRUTH=r.stl] \\
        freecadcmd examples-c/freecad_check.py

(freecadcmd passes no arguments to a script, hence the environment). The mesh file is Y up in a
unit frame, as the shipped examples are; the check turns it into what a FreeCAD user has — Z up,
80 mm tall, placed away from the origin — adds it to a document as a `Mesh::Feature`, calls
`restore_feature` and requires: a new `Mesh::Feature` in the same document named after the
source, one closed solid (`isSolid()`), no non-manifold edges, no self-intersections, and, with
SHAPEMEND_TRUTH, a restoration whose bounding box centre lies within 5 % of the object's size of
the true restoration's (so the part comes back in the document's frame); and a missing model
raises ShapemendError with the document left as it was. Prints one line per
check and exits non-zero on the first failure. SHAPEMEND_SETTINGS holds `name=value` pairs
separated by commas (e.g. `iterations=60,ttt=10,resolution=65`).
"""

import os
import sys
import traceback

import FreeCAD
import Mesh

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import freecad_macro  # noqa: E402

SIZE_MM = 80.0
OFFSET_MM = FreeCAD.Vector(100.0, -40.0, 25.0)


def as_freecad_user_has_it(path):
    """The unit-frame, Y-up mesh at `path` as an 80 mm, Z-up mesh (rotated +90° about X)."""
    mesh = Mesh.Mesh(path)
    turn = FreeCAD.Matrix()
    turn.rotateX(1.5707963267948966)
    mesh.transform(turn)
    scale = FreeCAD.Matrix()
    scale.scale(SIZE_MM, SIZE_MM, SIZE_MM)
    mesh.transform(scale)
    return mesh


def settings_from_environment():
    settings = {}
    text = os.environ.get("SHAPEMEND_SETTINGS", "")
    for pair in filter(None, text.split(",")):
        name, value = pair.split("=", 1)
        settings[name.strip()] = float(value) if "." in value else int(value)
    return settings


def check(condition, what):
    print(("ok     " if condition else "FAILED ") + what, flush=True)
    if not condition:
        raise SystemExit(1)


def run():
    model = os.environ["SHAPEMEND_MODEL"]
    document = FreeCAD.newDocument("shapemend_check")
    source = document.addObject("Mesh::Feature", "broken_mug")
    source.Mesh = as_freecad_user_has_it(os.environ["SHAPEMEND_MESH"])
    source.Placement = FreeCAD.Placement(OFFSET_MM, FreeCAD.Rotation())
    document.recompute()
    print(f"FreeCAD {'.'.join(FreeCAD.Version()[:3])}: source {source.Mesh.CountFacets} facets")

    try:
        freecad_macro.restore_feature(source, os.path.join(os.path.dirname(model), "absent.smm"))
        check(False, "a missing model raises ShapemendError")
    except freecad_macro.ShapemendError as e:
        check(len(document.Objects) == 1, f"a missing model raises and leaves the document as it was ({e.status})")
    restored = freecad_macro.restore_feature(source, model, **settings_from_environment())
    mesh = restored.Mesh
    check(restored.TypeId == "Mesh::Feature", f"restore_feature returned a Mesh::Feature ({restored.Name})")
    check(restored.Document is document, "it is in the source's document")
    check(restored.Name.startswith("broken_mug_restoration"), f"named after the source: {restored.Name}")
    check(mesh.CountFacets > 0, f"{mesh.CountFacets} facets")
    check(mesh.isSolid(), "isSolid()")
    check(not mesh.hasNonManifolds(), "no non-manifolds")
    check(not mesh.hasSelfIntersections(), "no self-intersections")
    check(mesh.countComponents() == 1, f"one piece ({mesh.countComponents()})")
    truth_path = os.environ.get("SHAPEMEND_TRUTH")
    if truth_path:
        truth = as_freecad_user_has_it(truth_path)
        truth.translate(OFFSET_MM.x, OFFSET_MM.y, OFFSET_MM.z)
        got, want = mesh.BoundBox.Center, truth.BoundBox.Center
        distance = (got - want).Length
        check(distance < 0.05 * SIZE_MM, f"in place: centre {distance:.2f} mm from the true part's")
    # The document holds both features and survives a recompute.
    document.recompute()
    check(len(document.Objects) == 2, "the document holds the source and the restoration")
    print("freecad check passed")


try:
    run()
except SystemExit as e:
    # freecadcmd ignores a script's exit status: leave it in a file CI reads, and say it.
    code = e.code if isinstance(e.code, int) else 1
    print(f"freecad check exit {code}")
    os._exit(code)
except Exception:
    traceback.print_exc()
    print("freecad check exit 1")
    os._exit(1)
os._exit(0)
