#!/usr/bin/env python3
"""Writes the seed inputs of the fuzz targets into fuzz/corpus/<target>/seed-*.

Every seed is a small valid file (tests/fuzz_corpus.rs checks that each `seed-*` file loads), so
the fuzzers start from inputs that reach deep into the parsers. The layouts follow the readers'
documentation in src/geometry/io/ and src/model/file.rs; run again after a format change:

    python3 fuzz/make_seeds.py
"""

import io
import json
import math
import os
import random
import struct
import zipfile
import zlib

CORPUS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "corpus")


def icosahedron():
    """12 vertices and 20 outward (counter-clockwise) triangles."""
    t = (1.0 + math.sqrt(5.0)) / 2.0
    v = [(-1, t, 0), (1, t, 0), (-1, -t, 0), (1, -t, 0),
         (0, -1, t), (0, 1, t), (0, -1, -t), (0, 1, -t),
         (t, 0, -1), (t, 0, 1), (-t, 0, -1), (-t, 0, 1)]
    f = [(0, 11, 5), (0, 5, 1), (0, 1, 7), (0, 7, 10), (0, 10, 11),
         (1, 5, 9), (5, 11, 4), (11, 10, 2), (10, 7, 6), (7, 1, 8),
         (3, 9, 4), (3, 4, 2), (3, 2, 6), (3, 6, 8), (3, 8, 9),
         (4, 9, 5), (2, 4, 11), (6, 2, 10), (8, 6, 7), (9, 8, 1)]
    return [tuple(float(c) for c in p) for p in v], f


def cube():
    """A unit cube as 8 vertices and 6 quads (outward)."""
    v = [(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0),
         (0, 0, 1), (1, 0, 1), (1, 1, 1), (0, 1, 1)]
    quads = [(0, 3, 2, 1), (4, 5, 6, 7), (0, 1, 5, 4),
             (1, 2, 6, 5), (2, 3, 7, 6), (3, 0, 4, 7)]
    return [tuple(float(c) for c in p) for p in v], quads


def write(target, name, data):
    folder = os.path.join(CORPUS, target)
    os.makedirs(folder, exist_ok=True)
    if isinstance(data, str):
        data = data.encode()
    with open(os.path.join(folder, "seed-" + name), "wb") as out:
        out.write(data)


def normal(a, b, c):
    u = [b[i] - a[i] for i in range(3)]
    w = [c[i] - a[i] for i in range(3)]
    n = [u[1] * w[2] - u[2] * w[1], u[2] * w[0] - u[0] * w[2], u[0] * w[1] - u[1] * w[0]]
    length = math.sqrt(sum(x * x for x in n)) or 1.0
    return [x / length for x in n]


def stl_seeds():
    v, f = icosahedron()
    body = bytearray()
    for tri in f:
        corners = [v[i] for i in tri]
        body += struct.pack("<3f", *normal(*corners))
        for p in corners:
            body += struct.pack("<3f", *p)
        body += b"\0\0"
    write("mesh_stl", "icosahedron-binary.stl",
          b"binary icosahedron".ljust(80, b"\0") + struct.pack("<I", len(f)) + body)
    # A binary file whose free-text header starts with "solid": told apart by its size.
    write("mesh_stl", "solid-header-binary.stl",
          b"solid looks like text\n".ljust(80, b" ") + struct.pack("<I", len(f)) + body)
    lines = ["solid icosahedron"]
    for tri in f:
        corners = [v[i] for i in tri]
        lines.append("  facet normal %g %g %g" % tuple(normal(*corners)))
        lines.append("    outer loop")
        for p in corners:
            lines.append("      vertex %r %r %r" % p)
        lines.append("    endloop")
        lines.append("  endfacet")
    lines.append("endsolid icosahedron")
    write("mesh_stl", "icosahedron-ascii.stl", "\n".join(lines) + "\n")
    # Upper-case keywords, CRLF, a quad loop (fanned), no final endsolid.
    write("mesh_stl", "quad-crlf.stl",
          "SOLID\r\nFACET NORMAL 0 0 1\r\nOUTER LOOP\r\nVERTEX 0 0 0\r\nVERTEX 1 0 0\r\n"
          "VERTEX 1 1 0\r\nVERTEX 0 1 0\r\nENDLOOP\r\nENDFACET\r\n")


def obj_seeds():
    v, f = icosahedron()
    text = "# icosahedron\no ico\n" + "".join("v %r %r %r\n" % p for p in v)
    text += "".join("f %d %d %d\n" % (a + 1, b + 1, c + 1) for a, b, c in f)
    write("mesh_obj", "icosahedron.obj", text)
    cv, quads = cube()
    text = "mtllib cube.mtl\ng cube\n"
    text += "".join("v %g %g %g 1 0.5 0\n" % p for p in cv)  # RGB colours
    text += "vt 0 0\nvt 1 0\nvt 1 1\nvn 0 0 1\nusemtl red\n"
    for k, q in enumerate(quads):
        if k % 3 == 0:
            text += "f " + " ".join("%d/%d/1" % (i + 1, 1 + j % 3) for j, i in enumerate(q)) + "\n"
        elif k % 3 == 1:
            text += "f " + " ".join("%d//1" % (i - 8) for i in q) + "  # relative\n"
        else:
            text += "f " + " ".join("%d/%d" % (i + 1, 1 + j % 3) for j, i in enumerate(q)) + "\n"
    text += "l 1 2 3\n"
    write("mesh_obj", "cube-mixed-corners.obj", text)
    # Homogeneous weights, a forward reference, CRLF line ends.
    write("mesh_obj", "weights-forward-crlf.obj",
          "f 1 2 3\r\nv 0 0 0 2\r\nv 2 0 0 2\r\nv 0 2 0 2\r\nv 0 0 2\r\nf 1 3 4\r\nf -4 -2 -3\r\n")


def ply_header(fmt, vertex_count, face_count, extra_vertex="", list_types="uchar int"):
    return ("ply\nformat %s 1.0\ncomment seed\nelement vertex %d\n"
            "property float x\nproperty float y\nproperty float z\n%s"
            "element face %d\nproperty list %s vertex_indices\nend_header\n"
            % (fmt, vertex_count, extra_vertex, face_count, list_types)).encode()


def ply_seeds():
    v, f = icosahedron()
    ascii_body = "".join("%r %r %r\n" % p for p in v) + "".join("3 %d %d %d\n" % t for t in f)
    write("mesh_ply", "icosahedron-ascii.ply",
          ply_header("ascii", len(v), len(f)) + ascii_body.encode())
    for fmt, order in (("binary_little_endian", "<"), ("binary_big_endian", ">")):
        body = b"".join(struct.pack(order + "3f", *p) for p in v)
        body += b"".join(struct.pack(order + "B3i", 3, *t) for t in f)
        write("mesh_ply", "icosahedron-%s.ply" % fmt, ply_header(fmt, len(v), len(f)) + body)
    # Extra properties before and after, an unrelated element, double coordinates, quads.
    cv, quads = cube()
    header = ("ply\nformat binary_little_endian 1.0\nobj_info made by hand\n"
              "element vertex %d\nproperty double x\nproperty double y\nproperty double z\n"
              "property uchar red\nproperty list uchar float uv\n"
              "element edge 1\nproperty int vertex1\nproperty int vertex2\n"
              "element face %d\nproperty uchar flags\nproperty list uint8 uint32 vertex_index\n"
              "end_header\n" % (len(cv), len(quads))).encode()
    body = b"".join(struct.pack("<3dBB2f", *p, 200, 2, 0.5, 0.25) for p in cv)
    body += struct.pack("<2i", 0, 1)
    body += b"".join(struct.pack("<BB4I", 1, 4, *q) for q in quads)
    write("mesh_ply", "cube-extras-binary.ply", header + body)


def off_seeds():
    v, f = icosahedron()
    text = "OFF\n# icosahedron\n%d %d 30\n" % (len(v), len(f))
    text += "".join("%r %r %r\n" % p for p in v) + "".join("3 %d %d %d\n" % t for t in f)
    write("mesh_off", "icosahedron.off", text)
    cv, quads = cube()
    text = "COFF %d %d 12\n" % (len(cv), len(quads))
    text += "".join("%g %g %g 255 0 0 255\n" % p for p in cv)
    text += "".join("4 %d %d %d %d 0.5 0.5 0.5\n" % q for q in quads)
    write("mesh_off", "cube-colours.off", text)
    # No keyword, counts only, blank lines and comments in between.
    text = "4 2 0\n\n0 0 0\n1 0 0 # x\n0 1 0\n0 0 1\n3 0 2 1\n3 0 1 3\n"
    write("mesh_off", "tetra-no-keyword.off", text)


def threemf_model(vertices, triangles, unit="millimeter", extra_objects="", build=None):
    vs = "".join('<vertex x="%r" y="%r" z="%r"/>' % p for p in vertices)
    ts = "".join('<triangle v1="%d" v2="%d" v3="%d"/>' % t for t in triangles)
    if build is None:
        build = '<item objectid="1"/>'
    return ('<?xml version="1.0" encoding="UTF-8"?>\n'
            '<model unit="%s" xml:lang="en-US" '
            'xmlns="http://schemas.microsoft.com/3dmanufacturing/core/2015/02">'
            '<resources><object id="1" type="model"><mesh><vertices>%s</vertices>'
            '<triangles>%s</triangles></mesh></object>%s</resources>'
            '<build>%s</build></model>\n' % (unit, vs, ts, extra_objects, build))


def threemf_package(model_xml, compression):
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", compression) as z:
        z.writestr("[Content_Types].xml",
                   '<?xml version="1.0" encoding="UTF-8"?><Types xmlns="http://schemas.'
                   'openxmlformats.org/package/2006/content-types"><Default Extension="rels" '
                   'ContentType="application/vnd.openxmlformats-package.relationships+xml"/>'
                   '<Default Extension="model" ContentType="application/vnd.ms-package.'
                   '3dmanufacturing-3dmodel+xml"/></Types>')
        z.writestr("_rels/.rels",
                   '<?xml version="1.0" encoding="UTF-8"?><Relationships xmlns="http://schemas.'
                   'openxmlformats.org/package/2006/relationships"><Relationship Target="/3D/'
                   '3dmodel.model" Id="rel0" Type="http://schemas.microsoft.com/3dmanufacturing/'
                   '2013/01/3dmodel"/></Relationships>')
        z.writestr("3D/3dmodel.model", model_xml)
    return buffer.getvalue()


def threemf_seeds():
    v, f = icosahedron()
    ico = threemf_model(v, f)
    write("mesh_3mf", "icosahedron-deflate.3mf", threemf_package(ico, zipfile.ZIP_DEFLATED))
    cv = [(0.0, 0.0, 0.0), (1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)]
    tetra = [(0, 2, 1), (0, 1, 3), (0, 3, 2), (1, 2, 3)]
    # Components placed twice through transforms, in inches.
    components = ('<object id="2" type="model"><components>'
                  '<component objectid="1" transform="1 0 0 0 1 0 0 0 1 5 0 0"/>'
                  '<component objectid="1"/></components></object>')
    placed = threemf_model(cv, tetra, unit="inch", extra_objects=components,
                           build='<item objectid="2" transform="0 1 0 -1 0 0 0 0 1 0 0 2"/>')
    write("mesh_3mf", "components-stored.3mf", threemf_package(placed, zipfile.ZIP_STORED))
    # The bare model XML: the target also wraps its input into a package.
    write("mesh_3mf", "tetra.model", threemf_model(cv, tetra, unit="centimeter"))
    write("mesh_3mf", "components.model", placed)


# Model files: the layout of src/model/file.rs.

def decoder_config(latent, width, layers, skip=None, style="replace", weight_norm=True,
                   leaky=False, dropout=0.0):
    return {"latent_dim": latent, "width": width, "hidden_layers": layers, "skip_layer": skip,
            "skip_style": style, "dropout": dropout, "weight_norm": weight_norm,
            "leaky_output": leaky}


def layer_dims(c):
    """(inputs, outputs) of every layer, as DecoderConfig::layer_dims."""
    inp = c["latent_dim"] + 3
    dims, previous = [], inp
    for layer in range(c["hidden_layers"]):
        inputs = inp if layer == 0 else (previous + inp if c["skip_layer"] == layer else previous)
        if c["skip_layer"] == layer + 1:
            outputs = c["width"] - (3 if c["skip_style"] == "concat" else inp)
        else:
            outputs = c["width"]
        dims.append((inputs, outputs))
        previous = outputs
    dims.append((previous, 1))
    return dims


def tensors(prefix, c):
    dims = layer_dims(c)
    last = len(dims) - 1
    out = []
    for index, (inputs, outputs) in enumerate(dims):
        layer = "%s.output" % prefix if index == last else "%s.hidden.%d" % (prefix, index)
        out.append(("%s.weight" % layer, [inputs, outputs]))
        if c["weight_norm"] and index != last:
            out.append(("%s.gain" % layer, [outputs]))
        out.append(("%s.bias" % layer, [outputs]))
    return out


def parameter_count(c):
    dims = layer_dims(c)
    last = len(dims) - 1
    return sum(i * o + o + (o if c["weight_norm"] and k != last else 0)
               for k, (i, o) in enumerate(dims))


def model_file(complete, break_, class_name, rng, version=1):
    architecture = {"complete": complete, "break": break_}
    count = parameter_count(complete) + (parameter_count(break_) if break_ else 0)
    header = {
        "format_version": version,
        "architecture": architecture,
        "class_name": class_name,
        "normalisation": "fractured-bbox-longest-side-1-y-up",
        "training": {"epochs": 3, "seconds": 1.5, "shapes": 4,
                     "final_losses": {"total": 0.5, "complete": 0.2, "break": 0.1,
                                      "fractured": 0.1, "restoration": 0.05, "code": 0.05},
                     "validation_cd": None, "kept_epoch": 3, "seed": 7},
        "parameter_count": count,
        "tool_version": "shapemend 0.1.0",
    }
    header = json.dumps(header, separators=(",", ":")).encode()
    table = tensors("complete", complete) + (tensors("break", break_) if break_ else [])
    out = bytearray(b"SHAPEMND" + struct.pack("<II", version, len(header)) + header)
    out += struct.pack("<I", len(table))
    for name, shape in table:
        out += struct.pack("<H", len(name)) + name.encode() + struct.pack("<B", len(shape))
        out += b"".join(struct.pack("<I", d) for d in shape)
        values = math.prod(shape)
        out += b"".join(struct.pack("<f", rng.uniform(-0.5, 0.5)) for _ in range(values))
    out += struct.pack("<I", zlib.crc32(out) & 0xFFFFFFFF)
    return bytes(out)


def model_seeds():
    rng = random.Random(4)
    # Both networks, a Concat skip, weight norm on f, a plain leaky g.
    complete = decoder_config(2, 4, 3, skip=1, style="concat", dropout=0.1)
    break_ = decoder_config(1, 3, 1, weight_norm=False, leaky=True)
    write("model_bytes", "concat-two-networks.smm", model_file(complete, break_, "mug", rng))
    # DeepSDF style: no break network, a Replace skip, no weight norm.
    complete = decoder_config(1, 5, 2, skip=1, style="replace", weight_norm=False)
    write("model_bytes", "replace-no-break.smm", model_file(complete, None, "vase\u00e9", rng))


def api_sequence_seeds():
    """Programs of the api_sequence target (fuzz/src/api_sequence.rs): op, slot, then the
    op's own bytes. A happy path with every stage and a cancel, occupancy input, and a program
    of invalid calls and values."""
    u64 = lambda v: struct.pack(">Q", v & 0xFFFFFFFFFFFFFFFF)
    happy = bytes([0, 0, 4, 0, 0, 6, 0, 0, 8, 0, 0, 0, 9, 0, 0, 12, 0, 13, 0, 2, 13, 0, 0,
                   14, 0, 2, 14, 0, 1, 13, 0, 1, 11, 0, 14, 0, 0, 5, 0, 13, 0, 1, 15, 0])
    write("api_sequence", "happy-path.bin", happy)
    occupancy = bytes([0, 1, 4, 1, 0, 8, 1, 1, 1, 10, 1, 0, 11, 1, 13, 1, 2, 10, 1, 2,
                       10, 1, 1, 13, 1, 0, 9, 1, 0, 11, 1, 15, 1])
    write("api_sequence", "occupancy.bin", occupancy)
    invalid = (bytes([11, 0, 1, 0, 3, 0]) + u64(5) + bytes([0, 0, 1, 0, 6, 7]) + u64(-1)
               + bytes([1, 0, 5, 2]) + u64(0) + bytes([2, 0, 5, 0]) + u64(0)
               + bytes([2, 0, 4, 4]) + u64(0) + bytes([6, 1, 1, 6, 2, 2, 6, 0, 3, 8, 1, 1, 0])
               + bytes([4, 1, 3]) + u64(1234) + bytes([8, 0, 0, 0, 11, 0, 13, 0, 5, 14, 0, 0]))
    write("api_sequence", "invalid-calls.bin", invalid)


if __name__ == "__main__":
    stl_seeds()
    obj_seeds()
    ply_seeds()
    off_seeds()
    threemf_seeds()
    model_seeds()
    api_sequence_seeds()
