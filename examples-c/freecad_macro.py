"""shapemend restore as a FreeCAD macro, using only ctypes (FreeCAD's Python has no cffi).

In FreeCAD (GUI): select a mesh object, set SHAPEMEND_MODEL to a model file (.smm) and run the
macro; it adds the restoration as a new mesh object beside the selected one. The library is found
through SHAPEMEND_LIBRARY (a path to libshapemend.so) or the system's library search path.

Headless (`freecadcmd`, or another macro): import this file and call

    feature = restore_feature(source_feature, model_path, iterations=150, clearance=-0.2)

which restores a `Mesh::Feature` (Z up, in the document's units) and returns the new
`Mesh::Feature` it added to the same document, named after the source. The GUI entry calls it.

Without FreeCAD it runs as a plain script on a mesh file, which is how CI tests the ctypes part:

    python3 freecad_macro.py MODEL.smm FRACTURED_MESH OUT_MESH [--iterations N] [--ttt N]
        [--resolution N] [--samples N] [--max-steps N]

`restore(lib, model_path, points, facets, ...)` is the FreeCAD-free core: a mesh as lists of
(x, y, z) points and (i, j, k) facets in, the restoration the same way out.
"""

import ctypes
import ctypes.util
import math
import os
import sys

SHAPEMEND_OK = 0
SHAPEMEND_CANCELLED = 7
SHAPEMEND_PART_RESTORATION = 2
SHAPEMEND_FORMAT_AUTO = 0
SHAPEMEND_STAGE_NAMES = {0: "sampling", 1: "infer", 2: "ttt", 3: "extract"}
OPTION_KEYS = {
    "threads": 1,
    "seed": 2,
    "iterations": 3,
    "ttt": 4,
    "points": 5,
    "resolution": 6,
    "up_axis": 7,
    "samples": 8,
}
FLOAT_OPTION_KEYS = {"ttt_alpha": 100, "clearance": 101}


class ShapemendProgress(ctypes.Structure):
    """`shapemend_progress` of include/shapemend.h."""

    _fields_ = [
        ("struct_size", ctypes.c_uint32),
        ("stage", ctypes.c_uint32),
        ("step", ctypes.c_uint32),
        ("total_steps", ctypes.c_uint32),
        ("loss", ctypes.c_float),
    ]


PROGRESS_FN = ctypes.CFUNCTYPE(ctypes.c_int32, ctypes.c_void_p, ctypes.POINTER(ShapemendProgress))


class ShapemendError(RuntimeError):
    """A failed call: the status code and the library's message."""

    def __init__(self, lib, what, status):
        length = lib.shapemend_last_error_message(None, 0)
        buffer = ctypes.create_string_buffer(length + 1)
        lib.shapemend_last_error_message(buffer, length + 1)
        name = lib.shapemend_status_str(status).decode()
        super().__init__(f"{what}: {name} ({status}): {buffer.value.decode(errors='replace')}")
        self.status = status


def load_library(path=None):
    """Opens libshapemend and declares the signatures used here (ctypes would guess wrong)."""
    path = path or os.environ.get("SHAPEMEND_LIBRARY") or ctypes.util.find_library("shapemend")
    if not path:
        raise OSError("libshapemend not found: set SHAPEMEND_LIBRARY to its path")
    lib = ctypes.CDLL(path)
    handle = ctypes.c_void_p
    out = ctypes.POINTER(ctypes.c_void_p)
    status = ctypes.c_uint32
    signatures = {
        "shapemend_abi_version": (ctypes.c_uint32, []),
        "shapemend_version_string": (ctypes.c_char_p, []),
        "shapemend_status_str": (ctypes.c_char_p, [status]),
        "shapemend_last_error_message": (ctypes.c_size_t, [ctypes.c_char_p, ctypes.c_size_t]),
        "shapemend_options_new": (status, [out]),
        "shapemend_options_set_int": (status, [handle, ctypes.c_uint32, ctypes.c_int64]),
        "shapemend_options_set_float": (status, [handle, ctypes.c_uint32, ctypes.c_double]),
        "shapemend_options_free": (None, [handle]),
        "shapemend_model_load": (status, [ctypes.c_char_p, out]),
        "shapemend_model_class_name": (ctypes.c_char_p, [handle]),
        "shapemend_model_free": (None, [handle]),
        "shapemend_mesh_from_arrays": (
            status,
            [
                ctypes.POINTER(ctypes.c_float),
                ctypes.c_size_t,
                ctypes.c_size_t,
                ctypes.POINTER(ctypes.c_uint32),
                ctypes.c_size_t,
                out,
            ],
        ),
        "shapemend_mesh_load": (status, [ctypes.c_char_p, out]),
        "shapemend_mesh_vertices": (
            status,
            [handle, ctypes.POINTER(ctypes.POINTER(ctypes.c_float)), ctypes.POINTER(ctypes.c_size_t)],
        ),
        "shapemend_mesh_indices": (
            status,
            [handle, ctypes.POINTER(ctypes.POINTER(ctypes.c_uint32)), ctypes.POINTER(ctypes.c_size_t)],
        ),
        "shapemend_mesh_save": (status, [handle, ctypes.c_char_p, ctypes.c_uint32]),
        "shapemend_mesh_free": (None, [handle]),
        "shapemend_job_new": (status, [handle, handle, out]),
        "shapemend_job_set_fractured_mesh": (status, [handle, handle]),
        "shapemend_job_run": (status, [handle, PROGRESS_FN, ctypes.c_void_p]),
        "shapemend_job_extract_mesh": (
            status,
            [handle, ctypes.c_uint32, PROGRESS_FN, ctypes.c_void_p, out],
        ),
        "shapemend_job_free": (None, [handle]),
    }
    # ABI minor 4 and later; an older library restores the same, without the warning.
    if hasattr(lib, "shapemend_job_reached_frame_edge"):
        signatures["shapemend_job_reached_frame_edge"] = (status, [handle, ctypes.POINTER(ctypes.c_int32)])
    for name, (restype, argtypes) in signatures.items():
        function = getattr(lib, name)
        function.restype = restype
        function.argtypes = argtypes
    return lib


def _check(lib, status, what):
    if status != SHAPEMEND_OK:
        raise ShapemendError(lib, what, status)


def mesh_to_lists(lib, mesh):
    """(points, facets) of a library mesh handle, copied into Python lists."""
    xyz = ctypes.POINTER(ctypes.c_float)()
    indices = ctypes.POINTER(ctypes.c_uint32)()
    vertex_count = ctypes.c_size_t()
    index_count = ctypes.c_size_t()
    _check(lib, lib.shapemend_mesh_vertices(mesh, ctypes.byref(xyz), ctypes.byref(vertex_count)), "vertices")
    _check(lib, lib.shapemend_mesh_indices(mesh, ctypes.byref(indices), ctypes.byref(index_count)), "indices")
    points = [(xyz[3 * v], xyz[3 * v + 1], xyz[3 * v + 2]) for v in range(vertex_count.value)]
    facets = [(indices[3 * t], indices[3 * t + 1], indices[3 * t + 2]) for t in range(index_count.value // 3)]
    return points, facets


def lists_to_mesh(lib, points, facets):
    """A library mesh handle (the caller frees it) from (points, facets) lists."""
    flat_points = (ctypes.c_float * (3 * len(points)))(*(c for p in points for c in p))
    flat_facets = (ctypes.c_uint32 * (3 * len(facets)))(*(i for f in facets for i in f))
    mesh = ctypes.c_void_p()
    _check(
        lib,
        lib.shapemend_mesh_from_arrays(
            flat_points, len(points), 0, flat_facets, len(flat_facets), ctypes.byref(mesh)
        ),
        "mesh from (points, facets)",
    )
    return mesh


def restore(lib, model_path, points, facets, settings=None, float_settings=None, progress=None):
    """The restoration of the broken object (points, facets) as (points, facets).

    `progress(stage_name, step, total_steps, loss)` is called on every step; returning True
    cancels, and the call then raises ShapemendError with status SHAPEMEND_CANCELLED.
    """
    handles = []  # (free function, handle), freed in reverse order whatever happens

    def keep(free, handle):
        handles.append((free, handle))
        return handle

    @PROGRESS_FN
    def on_progress(_userdata, report):
        r = report.contents
        if progress is None:
            return 0
        loss = None if math.isnan(r.loss) else r.loss
        try:
            return 1 if progress(SHAPEMEND_STAGE_NAMES.get(r.stage, "?"), r.step, r.total_steps, loss) else 0
        except Exception:  # an exception cannot cross C: cancel instead
            return 1

    try:
        options = keep(lib.shapemend_options_free, ctypes.c_void_p())
        _check(lib, lib.shapemend_options_new(ctypes.byref(options)), "options")
        for name, value in (settings or {}).items():
            _check(lib, lib.shapemend_options_set_int(options, OPTION_KEYS[name], value), name)
        for name, value in (float_settings or {}).items():
            _check(lib, lib.shapemend_options_set_float(options, FLOAT_OPTION_KEYS[name], value), name)
        model = keep(lib.shapemend_model_free, ctypes.c_void_p())
        _check(lib, lib.shapemend_model_load(os.fsencode(model_path), ctypes.byref(model)), "model")
        fractured = keep(lib.shapemend_mesh_free, lists_to_mesh(lib, points, facets))
        job = keep(lib.shapemend_job_free, ctypes.c_void_p())
        _check(lib, lib.shapemend_job_new(model, options, ctypes.byref(job)), "job")
        _check(lib, lib.shapemend_job_set_fractured_mesh(job, fractured), "input")
        _check(lib, lib.shapemend_job_run(job, on_progress, None), "restore")
        restoration = keep(lib.shapemend_mesh_free, ctypes.c_void_p())
        _check(
            lib,
            lib.shapemend_job_extract_mesh(
                job, SHAPEMEND_PART_RESTORATION, on_progress, None, ctypes.byref(restoration)
            ),
            "extract",
        )
        reached = ctypes.c_int32(0)
        if (
            hasattr(lib, "shapemend_job_reached_frame_edge")
            and lib.shapemend_job_reached_frame_edge(job, ctypes.byref(reached)) == SHAPEMEND_OK
            and reached.value
        ):
            print(
                "shapemend: warning: the predicted shape reaches the edge of the model's frame, so the "
                "restoration is cut off there (a break larger than the model was trained for; try a "
                "large-break model such as models/bottle-large.smm or models/cup-large.smm)",
                file=sys.stderr,
            )
        return mesh_to_lists(lib, restoration)
    finally:
        for free, handle in reversed(handles):
            free(handle)


def text_progress(stage, step, total, loss):
    """A one-line progress bar on stderr."""
    if step % 10 == 0 or step + 1 == total:
        filled = (step + 1) * 30 // max(total, 1)
        loss_text = "" if loss is None else f" loss {loss:.5f}"
        end = "\n" if step + 1 == total else ""
        print(f"\r{stage:8} [{'#' * filled}{'-' * (30 - filled)}] {step + 1}/{total}{loss_text}",
              end=end, file=sys.stderr, flush=True)
    return False


def split_settings(settings):
    """`name=value` settings as (integer options, float options) by OPTION_KEYS and
    FLOAT_OPTION_KEYS; an unknown name raises TypeError."""
    int_settings, float_settings = {}, {}
    for name, value in settings.items():
        if name in FLOAT_OPTION_KEYS:
            float_settings[name] = float(value)
        elif name in OPTION_KEYS:
            int_settings[name] = int(value)
        else:
            raise TypeError(f"unknown setting {name!r}")
    return int_settings, float_settings


def _triangles(points, facets):
    """The mesh as a list of triangles of three (x, y, z) tuples: the one form of mesh data that
    FreeCAD 0.20's `Mesh.Mesh(...)` takes safely (a `(points, facets)` tuple crashes it in
    `MeshCore::MeshKernel::AddFacets`)."""
    return [[tuple(points[i]) for i in facet] for facet in facets]


def restore_feature(source_feature, model_path, library=None, progress=None, **settings):
    """Restores the `Mesh::Feature` `source_feature` and returns the new `Mesh::Feature` holding
    the restoration, added to the source's document as `<source name>_restoration`.

    The mesh is read with its placement applied (document coordinates, Z up, document units) and
    the result is placed in the same coordinates. `settings` are the integer options of
    OPTION_KEYS (iterations, ttt, points, resolution, samples, threads, seed; `up_axis` defaults
    to 2, Z) and the float options of FLOAT_OPTION_KEYS (clearance in document units,
    ttt_alpha). `library` is an open library (`load_library()` when None). Raises
    ShapemendError on a failed restore (the document is then unchanged).
    """
    import Mesh  # noqa: F401  (only inside FreeCAD)

    lib = library or load_library()
    int_settings, float_settings = split_settings({"up_axis": 2, **settings})
    points, facets = source_feature.Mesh.Topology
    result_points, result_facets = restore(
        lib,
        model_path,
        [(p.x, p.y, p.z) for p in points],
        facets,
        settings=int_settings,
        float_settings=float_settings,
        progress=progress,
    )
    document = source_feature.Document
    feature = document.addObject("Mesh::Feature", source_feature.Name + "_restoration")
    feature.Label = source_feature.Label + " restoration"
    feature.Mesh = Mesh.Mesh(_triangles(result_points, result_facets))
    document.recompute()
    return feature


def run_in_freecad():
    """The GUI macro: restores the selected mesh object with the model in SHAPEMEND_MODEL."""
    import FreeCADGui

    selection = FreeCADGui.Selection.getSelection()
    if not selection or not hasattr(selection[0], "Mesh"):
        raise RuntimeError("select a mesh object first")
    model_path = os.environ.get("SHAPEMEND_MODEL")
    if not model_path:
        raise RuntimeError("set SHAPEMEND_MODEL to a model file (.smm)")
    restore_feature(selection[0], model_path, progress=text_progress)


def main(argv):
    """Plain-script mode: restores a mesh file and writes the restoration."""
    if len(argv) < 4:
        print(__doc__, file=sys.stderr)
        return 2
    model_path, mesh_path, out_path = argv[1:4]
    flags = {"--iterations": "iterations", "--ttt": "ttt", "--resolution": "resolution",
             "--samples": "samples", "--threads": "threads", "--points": "points"}
    settings = {}
    max_steps = None
    rest = argv[4:]
    if len(rest) % 2:
        print(__doc__, file=sys.stderr)
        return 2
    for flag, value in zip(rest[::2], rest[1::2]):
        if flag == "--max-steps":
            max_steps = int(value)
        elif flag in flags:
            settings[flags[flag]] = int(value)
        else:
            print(f"unknown flag {flag}", file=sys.stderr)
            return 2

    lib = load_library()
    if lib.shapemend_abi_version() >> 16 != 0:
        print("unsupported ABI major version", file=sys.stderr)
        return 1
    print(f"shapemend {lib.shapemend_version_string().decode()} via ctypes")
    # Read the file through the library, then hand it over as FreeCAD would: as lists.
    loaded = ctypes.c_void_p()
    _check(lib, lib.shapemend_mesh_load(os.fsencode(mesh_path), ctypes.byref(loaded)), "loading the mesh")
    try:
        points, facets = mesh_to_lists(lib, loaded)
    finally:
        lib.shapemend_mesh_free(loaded)
    print(f"{mesh_path}: {len(points)} points, {len(facets)} facets")

    steps = [0]

    def progress(stage, step, total, loss):
        steps[0] += 1
        text_progress(stage, step, total, loss)
        return max_steps is not None and steps[0] >= max_steps

    try:
        result_points, result_facets = restore(lib, model_path, points, facets, settings, progress=progress)
    except ShapemendError as e:
        if e.status == SHAPEMEND_CANCELLED:
            print(f"\ncancelled after {steps[0]} progress steps", file=sys.stderr)
            return 3
        print(f"\nerror: {e}", file=sys.stderr)
        return 1
    print(f"restoration: {len(result_points)} points, {len(result_facets)} facets")
    mesh = lists_to_mesh(lib, result_points, result_facets)
    try:
        _check(lib, lib.shapemend_mesh_save(mesh, os.fsencode(out_path), SHAPEMEND_FORMAT_AUTO), "saving")
    finally:
        lib.shapemend_mesh_free(mesh)
    print(f"wrote {out_path}")
    return 0


if __name__ == "__main__":
    try:
        import FreeCADGui
    except ImportError:
        sys.exit(main(sys.argv))
    # freecadcmd imports FreeCADGui too, but has no GUI to select from.
    if getattr(FreeCADGui, "getMainWindow", None) and FreeCADGui.getMainWindow():
        run_in_freecad()
