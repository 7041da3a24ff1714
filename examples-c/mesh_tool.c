/* mesh_tool: converts a mesh file through the shapemend C API and walks the mesh error paths.
 *
 *   mesh_tool IN_MESH OUT_MESH
 *
 * Loads IN_MESH, prints its size, passes it back in from host arrays with a non-zero stride (as a
 * host with its own vertex struct would), saves the copy as OUT_MESH, and checks that bad input
 * gives the documented status codes with the outputs left untouched. Exit status 0 on success.
 * (The full restore example joins it when the engine's C API lands.)
 */
#include <shapemend.h>

#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <math.h>

typedef struct host_vertex {
    float position[3];
    float colour[4];
} host_vertex;

static int failures = 0;

static void expect(shapemend_status got, shapemend_status want, const char *what) {
    if (got != want) {
        char message[256];
        shapemend_last_error_message(message, sizeof message);
        fprintf(stderr, "FAIL %s: got %u (%s), want %u: %s\n", what, got, shapemend_status_str(got), want, message);
        failures++;
    }
}

int main(int argc, char **argv) {
    if (argc != 3) {
        fprintf(stderr, "usage: %s IN_MESH OUT_MESH\n", argv[0]);
        return 2;
    }
    if (shapemend_abi_version() != SHAPEMEND_ABI_VERSION) {
        fprintf(stderr, "header and library ABI differ\n");
        return 1;
    }
    printf("shapemend %s\n", shapemend_version_string());

    shapemend_mesh *mesh = NULL;
    shapemend_status status = shapemend_mesh_load(argv[1], &mesh);
    if (status != SHAPEMEND_OK) {
        char message[512];
        shapemend_last_error_message(message, sizeof message);
        fprintf(stderr, "cannot load %s: %s\n", argv[1], message);
        return 1;
    }
    const float *xyz = NULL;
    const uint32_t *indices = NULL;
    size_t vertex_count = 0, index_count = 0;
    expect(shapemend_mesh_vertices(mesh, &xyz, &vertex_count), SHAPEMEND_OK, "vertices");
    expect(shapemend_mesh_indices(mesh, &indices, &index_count), SHAPEMEND_OK, "indices");
    printf("%s: %zu vertices, %zu triangles\n", argv[1], vertex_count, index_count / 3);

    /* The host's own vertex layout: position plus colour, 28 bytes apart. */
    host_vertex *host = malloc(vertex_count * sizeof *host);
    if (!host) return 1;
    for (size_t i = 0; i < vertex_count; i++) {
        memcpy(host[i].position, xyz + 3 * i, sizeof host[i].position);
        host[i].colour[0] = host[i].colour[1] = host[i].colour[2] = host[i].colour[3] = 1.0f;
    }
    shapemend_mesh *copy = NULL;
    expect(shapemend_mesh_from_arrays(host[0].position, vertex_count, sizeof *host, indices, index_count, &copy),
           SHAPEMEND_OK, "from_arrays with stride");
    if (copy) {
        expect(shapemend_mesh_save(copy, argv[2], SHAPEMEND_FORMAT_AUTO), SHAPEMEND_OK, "save");
    }

    /* Error paths: codes as documented, outputs untouched. */
    shapemend_mesh *untouched = (shapemend_mesh *)&failures;
    expect(shapemend_mesh_from_arrays(NULL, 3, 0, indices, 3, &untouched), SHAPEMEND_ERR_NULL_ARGUMENT, "NULL xyz");
    expect(shapemend_mesh_from_arrays(xyz, vertex_count, 0, indices, 2, &untouched), SHAPEMEND_ERR_INVALID_ARGUMENT,
           "index count not a multiple of 3");
    uint32_t out_of_range[3] = {0, 1, (uint32_t)vertex_count};
    expect(shapemend_mesh_from_arrays(xyz, vertex_count, 0, out_of_range, 3, &untouched),
           SHAPEMEND_ERR_INVALID_ARGUMENT, "index out of range");
    float nan_vertex[9] = {0, 0, 0, 1, 0, 0, 0, NAN, 0};
    uint32_t one_triangle[3] = {0, 1, 2};
    expect(shapemend_mesh_from_arrays(nan_vertex, 3, 0, one_triangle, 3, &untouched), SHAPEMEND_ERR_INVALID_ARGUMENT,
           "NaN coordinate");
    expect(shapemend_mesh_load("/nonexistent/mesh.stl", &untouched), SHAPEMEND_ERR_IO, "missing file");
    expect(shapemend_mesh_load(argv[1], NULL), SHAPEMEND_ERR_NULL_ARGUMENT, "NULL out");
    expect(shapemend_mesh_save(mesh, argv[2], 99), SHAPEMEND_ERR_INVALID_ARGUMENT, "unknown format");
    if (untouched != (shapemend_mesh *)&failures) {
        fprintf(stderr, "FAIL an output was written on failure\n");
        failures++;
    }
    if (strcmp(shapemend_status_str(12345), "unknown status") != 0) {
        fprintf(stderr, "FAIL status_str of an unknown code\n");
        failures++;
    }

    shapemend_mesh_free(copy);
    shapemend_mesh_free(mesh);
    shapemend_mesh_free(NULL);
    free(host);
    printf("%s: %d failures\n", argv[0], failures);
    return failures == 0 ? 0 : 1;
}
