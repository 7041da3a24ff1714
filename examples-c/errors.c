/* errors: walks every error path of docs/C_API.md and checks the documented status codes.
 *
 *   errors MODEL.smm SCRATCH_DIR
 *
 * NULL arguments, unknown enums and option keys, the wrong setter type, out-of-range values,
 * NaN and infinite coordinates, indices out of range, index counts that are not a multiple of 3,
 * zero counts, absurd sizes, bad paths, truncated, corrupt and foreign model bytes, calls out of
 * order, cancellation, an empty result, outputs left untouched on failure, _free(NULL) no-ops
 * and the status string of an unknown value. SCRATCH_DIR receives a few small files. Prints one
 * line per failed check; exit status 0 when all pass.
 */
#include <shapemend.h>

#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

static int checks = 0, failures = 0;

static void expect_status(shapemend_status got, shapemend_status want, const char *what, int line) {
    checks++;
    if (got != want) {
        char message[256];
        shapemend_last_error_message(message, sizeof message);
        fprintf(stderr, "FAIL line %d, %s: got %u (%s), want %u (%s); last error: %s\n", line, what, got,
                shapemend_status_str(got), want, shapemend_status_str(want), message);
        failures++;
    }
}

static void expect_true(int condition, const char *what, int line) {
    checks++;
    if (!condition) {
        fprintf(stderr, "FAIL line %d: %s\n", line, what);
        failures++;
    }
}

#define EXPECT(call, want) expect_status((call), (want), #call, __LINE__)
#define CHECK(condition) expect_true((condition), #condition, __LINE__)

/* Handles that must never be written by a failing call: distinct addresses never handed out. */
static char sentinel_bytes[4];
#define MODEL_SENTINEL ((shapemend_model *)(void *)&sentinel_bytes[0])
#define MESH_SENTINEL ((shapemend_mesh *)(void *)&sentinel_bytes[1])
#define JOB_SENTINEL ((shapemend_job *)(void *)&sentinel_bytes[2])
#define OPTIONS_SENTINEL ((shapemend_options *)(void *)&sentinel_bytes[3])

/* The tetrahedron used for mesh checks. */
static const float TETRA_XYZ[12] = {0, 0, 0, 1, 0, 0, 0, 1, 0, 0, 0, 1};
static const uint32_t TETRA_INDICES[12] = {0, 2, 1, 0, 1, 3, 0, 3, 2, 1, 2, 3};

/* CRC-32 (IEEE), as the model file's checksum. */
static uint32_t crc32(const uint8_t *bytes, size_t length) {
    uint32_t crc = 0xffffffffu;
    for (size_t i = 0; i < length; i++) {
        crc ^= bytes[i];
        for (int k = 0; k < 8; k++) crc = (crc >> 1) ^ (0xedb88320u & (0u - (crc & 1u)));
    }
    return ~crc;
}

static void reseal(uint8_t *bytes, size_t length) {
    uint32_t crc = crc32(bytes, length - 4);
    for (int k = 0; k < 4; k++) bytes[length - 4 + k] = (uint8_t)(crc >> (8 * k));
}

static uint8_t *read_file(const char *path, size_t *length) {
    FILE *file = fopen(path, "rb");
    if (!file) return NULL;
    uint8_t *bytes = NULL;
    if (fseek(file, 0, SEEK_END) == 0) {
        long size = ftell(file);
        if (size > 0 && fseek(file, 0, SEEK_SET) == 0 && (bytes = malloc((size_t)size))) {
            if (fread(bytes, 1, (size_t)size, file) != (size_t)size) {
                free(bytes);
                bytes = NULL;
            } else {
                *length = (size_t)size;
            }
        }
    }
    fclose(file);
    return bytes;
}

static void write_text(const char *path, const char *text) {
    FILE *file = fopen(path, "wb");
    if (file) {
        fputs(text, file);
        fclose(file);
    }
}

static void status_strings(void) {
    for (shapemend_status s = 0; s <= 10; s++) CHECK(strcmp(shapemend_status_str(s), "unknown status") != 0);
    CHECK(strcmp(shapemend_status_str(11), "unknown status") == 0);
    CHECK(strcmp(shapemend_status_str(0xffffffffu), "unknown status") == 0);
    CHECK(shapemend_abi_version() == SHAPEMEND_ABI_VERSION);
    CHECK(strlen(shapemend_version_string()) > 0);

    /* The last error message: full length returned, copy truncated and NUL-terminated. */
    shapemend_options *o = OPTIONS_SENTINEL;
    EXPECT(shapemend_options_new(NULL), SHAPEMEND_ERR_NULL_ARGUMENT);
    size_t length = shapemend_last_error_message(NULL, 0);
    CHECK(length > 4);
    char small[4] = {'x', 'x', 'x', 'x'};
    CHECK(shapemend_last_error_message(small, sizeof small) == length);
    CHECK(small[3] == '\0' && strlen(small) == 3);
    char *full = malloc(length + 1);
    if (full) {
        CHECK(shapemend_last_error_message(full, length + 1) == length);
        CHECK(strlen(full) == length);
        free(full);
    }
    CHECK(o == OPTIONS_SENTINEL);
}

static void options_errors(void) {
    shapemend_options *o = NULL;
    EXPECT(shapemend_options_new(&o), SHAPEMEND_OK);
    EXPECT(shapemend_options_set_int(NULL, SHAPEMEND_OPT_SEED, 1), SHAPEMEND_ERR_NULL_ARGUMENT);
    EXPECT(shapemend_options_set_float(NULL, SHAPEMEND_OPT_CLEARANCE, 1.0), SHAPEMEND_ERR_NULL_ARGUMENT);
    /* Unknown keys and the wrong setter. */
    EXPECT(shapemend_options_set_int(o, 0, 1), SHAPEMEND_ERR_INVALID_ARGUMENT);
    EXPECT(shapemend_options_set_int(o, 9999, 1), SHAPEMEND_ERR_INVALID_ARGUMENT);
    EXPECT(shapemend_options_set_float(o, 9999, 1.0), SHAPEMEND_ERR_INVALID_ARGUMENT);
    EXPECT(shapemend_options_set_int(o, SHAPEMEND_OPT_TTT_ALPHA, 1), SHAPEMEND_ERR_INVALID_ARGUMENT);
    EXPECT(shapemend_options_set_int(o, SHAPEMEND_OPT_CLEARANCE, 0), SHAPEMEND_ERR_INVALID_ARGUMENT);
    EXPECT(shapemend_options_set_float(o, SHAPEMEND_OPT_THREADS, 1.0), SHAPEMEND_ERR_INVALID_ARGUMENT);
    EXPECT(shapemend_options_set_float(o, SHAPEMEND_OPT_GRID_RESOLUTION, 64.0), SHAPEMEND_ERR_INVALID_ARGUMENT);
    /* Values out of range. */
    EXPECT(shapemend_options_set_int(o, SHAPEMEND_OPT_THREADS, -1), SHAPEMEND_ERR_INVALID_ARGUMENT);
    EXPECT(shapemend_options_set_int(o, SHAPEMEND_OPT_THREADS, 1025), SHAPEMEND_ERR_INVALID_ARGUMENT);
    EXPECT(shapemend_options_set_int(o, SHAPEMEND_OPT_INFER_ITERATIONS, 0), SHAPEMEND_ERR_INVALID_ARGUMENT);
    EXPECT(shapemend_options_set_int(o, SHAPEMEND_OPT_INFER_ITERATIONS, INT64_MAX), SHAPEMEND_ERR_INVALID_ARGUMENT);
    EXPECT(shapemend_options_set_int(o, SHAPEMEND_OPT_TTT_ITERATIONS, -1), SHAPEMEND_ERR_INVALID_ARGUMENT);
    EXPECT(shapemend_options_set_int(o, SHAPEMEND_OPT_POINTS_PER_ITERATION, 0), SHAPEMEND_ERR_INVALID_ARGUMENT);
    EXPECT(shapemend_options_set_int(o, SHAPEMEND_OPT_GRID_RESOLUTION, 7), SHAPEMEND_ERR_INVALID_ARGUMENT);
    EXPECT(shapemend_options_set_int(o, SHAPEMEND_OPT_GRID_RESOLUTION, 1026), SHAPEMEND_ERR_INVALID_ARGUMENT);
    EXPECT(shapemend_options_set_int(o, SHAPEMEND_OPT_UP_AXIS, 3), SHAPEMEND_ERR_INVALID_ARGUMENT);
    EXPECT(shapemend_options_set_int(o, SHAPEMEND_OPT_UP_AXIS, -1), SHAPEMEND_ERR_INVALID_ARGUMENT);
    EXPECT(shapemend_options_set_float(o, SHAPEMEND_OPT_TTT_ALPHA, NAN), SHAPEMEND_ERR_INVALID_ARGUMENT);
    EXPECT(shapemend_options_set_float(o, SHAPEMEND_OPT_TTT_ALPHA, -1.0), SHAPEMEND_ERR_INVALID_ARGUMENT);
    EXPECT(shapemend_options_set_float(o, SHAPEMEND_OPT_CLEARANCE, INFINITY), SHAPEMEND_ERR_INVALID_ARGUMENT);
    EXPECT(shapemend_options_set_float(o, SHAPEMEND_OPT_INFER_LEARNING_RATE, 0.0), SHAPEMEND_ERR_INVALID_ARGUMENT);
    EXPECT(shapemend_options_set_float(o, SHAPEMEND_OPT_TTT_LEARNING_RATE, -NAN), SHAPEMEND_ERR_INVALID_ARGUMENT);
    EXPECT(shapemend_options_set_float(o, SHAPEMEND_OPT_JOIN_SKIN_DEPTH, NAN), SHAPEMEND_ERR_INVALID_ARGUMENT);
    EXPECT(shapemend_options_set_float(o, SHAPEMEND_OPT_JOIN_SKIN_DEPTH + 1, 0.05), SHAPEMEND_ERR_INVALID_ARGUMENT);
    /* And the valid ones. */
    EXPECT(shapemend_options_set_int(o, SHAPEMEND_OPT_THREADS, 0), SHAPEMEND_OK);
    EXPECT(shapemend_options_set_int(o, SHAPEMEND_OPT_SEED, -1), SHAPEMEND_OK);
    EXPECT(shapemend_options_set_int(o, SHAPEMEND_OPT_UP_AXIS, 2), SHAPEMEND_OK);
    EXPECT(shapemend_options_set_int(o, SHAPEMEND_OPT_TTT_ITERATIONS, 0), SHAPEMEND_OK);
    EXPECT(shapemend_options_set_float(o, SHAPEMEND_OPT_CLEARANCE, -0.2), SHAPEMEND_OK);
    EXPECT(shapemend_options_set_float(o, SHAPEMEND_OPT_TTT_ALPHA, 0.0), SHAPEMEND_OK);
    EXPECT(shapemend_options_set_float(o, SHAPEMEND_OPT_JOIN_SKIN_DEPTH, 0.05), SHAPEMEND_OK);
    EXPECT(shapemend_options_set_float(o, SHAPEMEND_OPT_JOIN_SKIN_DEPTH, -1.0), SHAPEMEND_OK);
    shapemend_options_free(o);
}

static void mesh_errors(const char *scratch) {
    shapemend_mesh *m = MESH_SENTINEL;
    EXPECT(shapemend_mesh_from_arrays(NULL, 4, 0, TETRA_INDICES, 12, &m), SHAPEMEND_ERR_NULL_ARGUMENT);
    EXPECT(shapemend_mesh_from_arrays(TETRA_XYZ, 4, 0, NULL, 12, &m), SHAPEMEND_ERR_NULL_ARGUMENT);
    EXPECT(shapemend_mesh_from_arrays(TETRA_XYZ, 4, 0, TETRA_INDICES, 12, NULL), SHAPEMEND_ERR_NULL_ARGUMENT);
    EXPECT(shapemend_mesh_from_arrays(TETRA_XYZ, 0, 0, TETRA_INDICES, 12, &m), SHAPEMEND_ERR_INVALID_ARGUMENT);
    EXPECT(shapemend_mesh_from_arrays(TETRA_XYZ, 4, 0, TETRA_INDICES, 0, &m), SHAPEMEND_ERR_INVALID_ARGUMENT);
    EXPECT(shapemend_mesh_from_arrays(TETRA_XYZ, 4, 0, TETRA_INDICES, 11, &m), SHAPEMEND_ERR_INVALID_ARGUMENT);
    EXPECT(shapemend_mesh_from_arrays(TETRA_XYZ, 4, 8, TETRA_INDICES, 12, &m), SHAPEMEND_ERR_INVALID_ARGUMENT);
    EXPECT(shapemend_mesh_from_arrays(TETRA_XYZ, 2, 13, TETRA_INDICES, 3, &m), SHAPEMEND_ERR_INVALID_ARGUMENT);
    const uint32_t out_of_range[3] = {0, 1, 4};
    EXPECT(shapemend_mesh_from_arrays(TETRA_XYZ, 4, 0, out_of_range, 3, &m), SHAPEMEND_ERR_INVALID_ARGUMENT);
    float bad[12];
    memcpy(bad, TETRA_XYZ, sizeof bad);
    bad[5] = NAN;
    EXPECT(shapemend_mesh_from_arrays(bad, 4, 0, TETRA_INDICES, 12, &m), SHAPEMEND_ERR_INVALID_ARGUMENT);
    bad[5] = -INFINITY;
    EXPECT(shapemend_mesh_from_arrays(bad, 4, 0, TETRA_INDICES, 12, &m), SHAPEMEND_ERR_INVALID_ARGUMENT);
    /* Absurd sizes are refused before the arrays are read. */
    EXPECT(shapemend_mesh_from_arrays(TETRA_XYZ, SIZE_MAX / 16, 0, TETRA_INDICES, 12, &m), SHAPEMEND_ERR_OUT_OF_MEMORY);
    EXPECT(shapemend_mesh_from_arrays(TETRA_XYZ, 4, 0, TETRA_INDICES, SIZE_MAX / 2 - (SIZE_MAX / 2) % 3, &m),
           SHAPEMEND_ERR_OUT_OF_MEMORY);

    /* Paths. */
    char path[4096];
    EXPECT(shapemend_mesh_load(NULL, &m), SHAPEMEND_ERR_NULL_ARGUMENT);
    EXPECT(shapemend_mesh_load("/nonexistent/shapemend/broken.stl", &m), SHAPEMEND_ERR_IO);
    EXPECT(shapemend_mesh_load("\xff\xfe.stl", &m), SHAPEMEND_ERR_INVALID_ARGUMENT);
    snprintf(path, sizeof path, "%s/garbage.off", scratch);
    write_text(path, "OFF\n3 1 0\n0 0 0\n");
    EXPECT(shapemend_mesh_load(path, &m), SHAPEMEND_ERR_FORMAT);
    snprintf(path, sizeof path, "%s/garbage.stl", scratch);
    write_text(path, "solid x\n facet normal 0 0 1\n outer loop\n vertex 0 0 nan\n");
    EXPECT(shapemend_mesh_load(path, &m), SHAPEMEND_ERR_FORMAT);
    snprintf(path, sizeof path, "%s/mesh.unknown", scratch);
    write_text(path, "whatever");
    EXPECT(shapemend_mesh_load(path, &m), SHAPEMEND_ERR_FORMAT);
    CHECK(m == MESH_SENTINEL);

    shapemend_mesh *tetra = NULL;
    EXPECT(shapemend_mesh_from_arrays(TETRA_XYZ, 4, 0, TETRA_INDICES, 12, &tetra), SHAPEMEND_OK);
    const float *xyz = (const float *)TETRA_XYZ;
    const uint32_t *indices = TETRA_INDICES;
    size_t count = 12345;
    EXPECT(shapemend_mesh_vertices(NULL, &xyz, &count), SHAPEMEND_ERR_NULL_ARGUMENT);
    EXPECT(shapemend_mesh_vertices(tetra, NULL, &count), SHAPEMEND_ERR_NULL_ARGUMENT);
    EXPECT(shapemend_mesh_vertices(tetra, &xyz, NULL), SHAPEMEND_ERR_NULL_ARGUMENT);
    EXPECT(shapemend_mesh_indices(NULL, &indices, &count), SHAPEMEND_ERR_NULL_ARGUMENT);
    EXPECT(shapemend_mesh_indices(tetra, NULL, &count), SHAPEMEND_ERR_NULL_ARGUMENT);
    CHECK(xyz == TETRA_XYZ && indices == TETRA_INDICES && count == 12345);
    EXPECT(shapemend_mesh_save(NULL, "x.stl", SHAPEMEND_FORMAT_STL), SHAPEMEND_ERR_NULL_ARGUMENT);
    EXPECT(shapemend_mesh_save(tetra, NULL, SHAPEMEND_FORMAT_STL), SHAPEMEND_ERR_NULL_ARGUMENT);
    snprintf(path, sizeof path, "%s/tetra.stl", scratch);
    EXPECT(shapemend_mesh_save(tetra, path, 6), SHAPEMEND_ERR_INVALID_ARGUMENT);
    EXPECT(shapemend_mesh_save(tetra, path, 0xffffffffu), SHAPEMEND_ERR_INVALID_ARGUMENT);
    EXPECT(shapemend_mesh_save(tetra, "/nonexistent/shapemend/tetra.stl", SHAPEMEND_FORMAT_STL), SHAPEMEND_ERR_IO);
    snprintf(path, sizeof path, "%s/tetra.unknown", scratch);
    EXPECT(shapemend_mesh_save(tetra, path, SHAPEMEND_FORMAT_AUTO), SHAPEMEND_ERR_FORMAT);
    snprintf(path, sizeof path, "%s/tetra.stl", scratch);
    EXPECT(shapemend_mesh_save(tetra, path, SHAPEMEND_FORMAT_AUTO), SHAPEMEND_OK);
    shapemend_mesh_free(tetra);
}

static void model_errors(const char *model_path, const char *scratch) {
    shapemend_model *m = MODEL_SENTINEL;
    EXPECT(shapemend_model_load(NULL, &m), SHAPEMEND_ERR_NULL_ARGUMENT);
    EXPECT(shapemend_model_load(model_path, NULL), SHAPEMEND_ERR_NULL_ARGUMENT);
    EXPECT(shapemend_model_load("/nonexistent/shapemend/model.smm", &m), SHAPEMEND_ERR_IO);
    EXPECT(shapemend_model_load(scratch, &m), SHAPEMEND_ERR_IO); /* a directory */
    EXPECT(shapemend_model_load("\xc3\x28.smm", &m), SHAPEMEND_ERR_INVALID_ARGUMENT);
    char path[4096];
    snprintf(path, sizeof path, "%s/garbage.smm", scratch);
    write_text(path, "not a model file at all");
    EXPECT(shapemend_model_load(path, &m), SHAPEMEND_ERR_FORMAT);

    size_t length = 0;
    uint8_t *bytes = read_file(model_path, &length);
    CHECK(bytes != NULL && length > 64);
    if (!bytes) return;
    EXPECT(shapemend_model_load_from_memory(NULL, length, &m), SHAPEMEND_ERR_NULL_ARGUMENT);
    EXPECT(shapemend_model_load_from_memory(bytes, length, NULL), SHAPEMEND_ERR_NULL_ARGUMENT);
    EXPECT(shapemend_model_load_from_memory(bytes, 0, &m), SHAPEMEND_ERR_FORMAT);
    EXPECT(shapemend_model_load_from_memory(bytes, length / 2, &m), SHAPEMEND_ERR_FORMAT);
    EXPECT(shapemend_model_load_from_memory(bytes, length - 1, &m), SHAPEMEND_ERR_FORMAT);
    EXPECT(shapemend_model_load_from_memory(bytes, SIZE_MAX, &m), SHAPEMEND_ERR_OUT_OF_MEMORY);

    uint8_t *copy = malloc(length);
    if (copy) {
        memcpy(copy, bytes, length);
        copy[length / 2] ^= 0x5a; /* corrupt: the checksum no longer matches */
        EXPECT(shapemend_model_load_from_memory(copy, length, &m), SHAPEMEND_ERR_FORMAT);

        memcpy(copy, bytes, length);
        copy[0] = 'X'; /* not a model file */
        EXPECT(shapemend_model_load_from_memory(copy, length, &m), SHAPEMEND_ERR_FORMAT);

        memcpy(copy, bytes, length);
        copy[8] = 99; /* another format version */
        EXPECT(shapemend_model_load_from_memory(copy, length, &m), SHAPEMEND_ERR_MODEL_INCOMPATIBLE);

        /* Another architecture: the header declares a wider network than the weights hold.
         * Bump the first digit of the first "width" value and reseal the checksum. */
        memcpy(copy, bytes, length);
        uint32_t header_length = (uint32_t)copy[12] | (uint32_t)copy[13] << 8 | (uint32_t)copy[14] << 16 |
                                 (uint32_t)copy[15] << 24;
        char *header = (char *)copy + 16;
        char *width = NULL;
        for (uint32_t i = 0; header_length > 8 && i < header_length - 8 && !width; i++) {
            if (memcmp(header + i, "\"width\":", 8) == 0) width = header + i + 8;
        }
        CHECK(width != NULL && *width >= '1' && *width <= '9');
        if (width) {
            *width = *width == '9' ? '8' : (char)(*width + 1);
            reseal(copy, length);
            EXPECT(shapemend_model_load_from_memory(copy, length, &m), SHAPEMEND_ERR_MODEL_INCOMPATIBLE);
        }
        free(copy);
    }
    CHECK(m == MODEL_SENTINEL);

    /* The bytes are copied: the model stays valid after the host frees them. */
    shapemend_model *model = NULL;
    EXPECT(shapemend_model_load_from_memory(bytes, length, &model), SHAPEMEND_OK);
    memset(bytes, 0, length);
    free(bytes);
    const char *name = shapemend_model_class_name(model);
    CHECK(name != NULL && strlen(name) > 0);
    CHECK(shapemend_model_class_name(NULL) == NULL);
    shapemend_model_free(model);
}

/* A sphere of radius 0.6 broken by the plane x = 0.2, sampled on a grid: points and occupancy. */
enum { GRID = 14, SAMPLES = GRID * GRID * GRID };
static float sample_xyz[3 * SAMPLES], sample_occupancy[SAMPLES];

static void make_samples(void) {
    size_t n = 0;
    for (int i = 0; i < GRID; i++)
        for (int j = 0; j < GRID; j++)
            for (int k = 0; k < GRID; k++, n++) {
                float x = -1.0f + 2.0f * (float)i / (GRID - 1), y = -1.0f + 2.0f * (float)j / (GRID - 1),
                      z = -1.0f + 2.0f * (float)k / (GRID - 1);
                sample_xyz[3 * n] = x;
                sample_xyz[3 * n + 1] = y;
                sample_xyz[3 * n + 2] = z;
                sample_occupancy[n] = x * x + y * y + z * z < 0.36f && x < 0.2f ? 1.0f : 0.0f;
            }
}

typedef struct cancel_after {
    int calls;
    int limit;
} cancel_after;

/* Counts reports and cancels at the limit. */
static int32_t cancel_at_limit(void *userdata, const shapemend_progress *progress) {
    cancel_after *state = userdata;
    if (progress->struct_size < sizeof(shapemend_progress)) return 1;
    return ++state->calls >= state->limit;
}

static void job_errors(const char *model_path) {
    shapemend_model *model = NULL;
    EXPECT(shapemend_model_load(model_path, &model), SHAPEMEND_OK);
    if (!model) return;
    shapemend_options *options = NULL;
    EXPECT(shapemend_options_new(&options), SHAPEMEND_OK);
    EXPECT(shapemend_options_set_int(options, SHAPEMEND_OPT_THREADS, 2), SHAPEMEND_OK);
    EXPECT(shapemend_options_set_int(options, SHAPEMEND_OPT_INFER_ITERATIONS, 10), SHAPEMEND_OK);
    EXPECT(shapemend_options_set_int(options, SHAPEMEND_OPT_TTT_ITERATIONS, 2), SHAPEMEND_OK);
    EXPECT(shapemend_options_set_int(options, SHAPEMEND_OPT_POINTS_PER_ITERATION, 256), SHAPEMEND_OK);
    EXPECT(shapemend_options_set_int(options, SHAPEMEND_OPT_GRID_RESOLUTION, 17), SHAPEMEND_OK);
    EXPECT(shapemend_options_set_int(options, SHAPEMEND_OPT_SAMPLE_COUNT, 2000), SHAPEMEND_OK);

    shapemend_job *j = JOB_SENTINEL;
    EXPECT(shapemend_job_new(NULL, options, &j), SHAPEMEND_ERR_NULL_ARGUMENT);
    EXPECT(shapemend_job_new(model, options, NULL), SHAPEMEND_ERR_NULL_ARGUMENT);
    CHECK(j == JOB_SENTINEL);
    shapemend_job *defaults = NULL;
    EXPECT(shapemend_job_new(model, NULL, &defaults), SHAPEMEND_OK); /* NULL options = defaults */
    shapemend_job_free(defaults);

    shapemend_job *job = NULL;
    EXPECT(shapemend_job_new(model, options, &job), SHAPEMEND_OK);
    /* The job keeps copies: options and model may go first. */
    shapemend_options_free(options);
    shapemend_model_free(model);
    if (!job) return;

    /* Out of order. */
    shapemend_mesh *m = MESH_SENTINEL;
    EXPECT(shapemend_job_infer(job, NULL, NULL), SHAPEMEND_ERR_BAD_STATE);
    EXPECT(shapemend_job_run(job, NULL, NULL), SHAPEMEND_ERR_BAD_STATE);
    EXPECT(shapemend_job_ttt(job, NULL, NULL), SHAPEMEND_ERR_BAD_STATE);
    EXPECT(shapemend_job_extract_mesh(job, SHAPEMEND_PART_COMPLETE, NULL, NULL, &m), SHAPEMEND_ERR_BAD_STATE);

    /* Bad input. */
    make_samples();
    EXPECT(shapemend_job_set_fractured_occupancy(NULL, sample_xyz, sample_occupancy, SAMPLES),
           SHAPEMEND_ERR_NULL_ARGUMENT);
    EXPECT(shapemend_job_set_fractured_occupancy(job, NULL, sample_occupancy, SAMPLES), SHAPEMEND_ERR_NULL_ARGUMENT);
    EXPECT(shapemend_job_set_fractured_occupancy(job, sample_xyz, NULL, SAMPLES), SHAPEMEND_ERR_NULL_ARGUMENT);
    EXPECT(shapemend_job_set_fractured_occupancy(job, sample_xyz, sample_occupancy, 0), SHAPEMEND_ERR_INVALID_ARGUMENT);
    EXPECT(shapemend_job_set_fractured_occupancy(job, sample_xyz, sample_occupancy, SIZE_MAX / 4),
           SHAPEMEND_ERR_OUT_OF_MEMORY);
    float saved = sample_xyz[10];
    sample_xyz[10] = NAN;
    EXPECT(shapemend_job_set_fractured_occupancy(job, sample_xyz, sample_occupancy, SAMPLES),
           SHAPEMEND_ERR_INVALID_ARGUMENT);
    sample_xyz[10] = INFINITY;
    EXPECT(shapemend_job_set_fractured_occupancy(job, sample_xyz, sample_occupancy, SAMPLES),
           SHAPEMEND_ERR_INVALID_ARGUMENT);
    sample_xyz[10] = saved;
    saved = sample_occupancy[5];
    sample_occupancy[5] = 1.5f;
    EXPECT(shapemend_job_set_fractured_occupancy(job, sample_xyz, sample_occupancy, SAMPLES),
           SHAPEMEND_ERR_INVALID_ARGUMENT);
    sample_occupancy[5] = NAN;
    EXPECT(shapemend_job_set_fractured_occupancy(job, sample_xyz, sample_occupancy, SAMPLES),
           SHAPEMEND_ERR_INVALID_ARGUMENT);
    sample_occupancy[5] = saved;
    static float all_inside[SAMPLES], all_outside[SAMPLES];
    for (size_t i = 0; i < SAMPLES; i++) all_inside[i] = 1.0f;
    EXPECT(shapemend_job_set_fractured_occupancy(job, sample_xyz, all_inside, SAMPLES), SHAPEMEND_ERR_INVALID_ARGUMENT);
    EXPECT(shapemend_job_set_fractured_occupancy(job, sample_xyz, all_outside, SAMPLES),
           SHAPEMEND_ERR_INVALID_ARGUMENT);
    EXPECT(shapemend_job_set_fractured_mesh(job, NULL), SHAPEMEND_ERR_NULL_ARGUMENT);
    const float flat_xyz[9] = {0, 0, 0, 1, 0, 0, 0, 1, 0};
    const uint32_t flat_indices[3] = {0, 1, 2};
    shapemend_mesh *flat = NULL;
    EXPECT(shapemend_mesh_from_arrays(flat_xyz, 3, 0, flat_indices, 3, &flat), SHAPEMEND_OK);
    EXPECT(shapemend_job_set_fractured_mesh(job, flat), SHAPEMEND_ERR_INVALID_ARGUMENT); /* no inside */
    EXPECT(shapemend_job_set_fractured_mesh(NULL, flat), SHAPEMEND_ERR_NULL_ARGUMENT);
    shapemend_mesh_free(flat);
    /* None of that left input behind. */
    EXPECT(shapemend_job_infer(job, NULL, NULL), SHAPEMEND_ERR_BAD_STATE);

    /* Input, but extract and ttt still need infer. */
    EXPECT(shapemend_job_set_fractured_occupancy(job, sample_xyz, sample_occupancy, SAMPLES), SHAPEMEND_OK);
    EXPECT(shapemend_job_ttt(job, NULL, NULL), SHAPEMEND_ERR_BAD_STATE);
    EXPECT(shapemend_job_extract_mesh(job, SHAPEMEND_PART_RESTORATION, NULL, NULL, &m), SHAPEMEND_ERR_BAD_STATE);

    /* A callback's non-zero answer cancels; the job runs again afterwards. */
    cancel_after third = {0, 3};
    EXPECT(shapemend_job_run(job, cancel_at_limit, &third), SHAPEMEND_CANCELLED);
    CHECK(third.calls == 3);
    EXPECT(shapemend_job_extract_mesh(job, SHAPEMEND_PART_COMPLETE, NULL, NULL, &m), SHAPEMEND_ERR_BAD_STATE);
    EXPECT(shapemend_job_run(job, NULL, NULL), SHAPEMEND_OK);

    /* shapemend_job_cancel is sticky until the next run. */
    shapemend_job_cancel(job);
    EXPECT(shapemend_job_ttt(job, NULL, NULL), SHAPEMEND_CANCELLED);
    EXPECT(shapemend_job_extract_mesh(job, SHAPEMEND_PART_COMPLETE, NULL, NULL, &m), SHAPEMEND_CANCELLED);
    EXPECT(shapemend_job_run(job, NULL, NULL), SHAPEMEND_OK);

    /* Extraction arguments. */
    EXPECT(shapemend_job_extract_mesh(NULL, SHAPEMEND_PART_COMPLETE, NULL, NULL, &m), SHAPEMEND_ERR_NULL_ARGUMENT);
    EXPECT(shapemend_job_extract_mesh(job, SHAPEMEND_PART_COMPLETE, NULL, NULL, NULL), SHAPEMEND_ERR_NULL_ARGUMENT);
    EXPECT(shapemend_job_extract_mesh(job, 3, NULL, NULL, &m), SHAPEMEND_ERR_INVALID_ARGUMENT);
    EXPECT(shapemend_job_extract_mesh(job, 0xffffffffu, NULL, NULL, &m), SHAPEMEND_ERR_INVALID_ARGUMENT);
    cancel_after first = {0, 1};
    EXPECT(shapemend_job_extract_mesh(job, SHAPEMEND_PART_COMPLETE, cancel_at_limit, &first, &m), SHAPEMEND_CANCELLED);
    CHECK(first.calls == 1);
    CHECK(m == MESH_SENTINEL);

    shapemend_timings timings;
    EXPECT(shapemend_job_timings(NULL, &timings), SHAPEMEND_ERR_NULL_ARGUMENT);
    EXPECT(shapemend_job_timings(job, NULL), SHAPEMEND_ERR_NULL_ARGUMENT);
    EXPECT(shapemend_job_timings(job, &timings), SHAPEMEND_OK);
    CHECK(timings.infer_seconds > 0.0);
    int32_t reached = -1;
    EXPECT(shapemend_job_reached_frame_edge(NULL, &reached), SHAPEMEND_ERR_NULL_ARGUMENT);
    EXPECT(shapemend_job_reached_frame_edge(job, NULL), SHAPEMEND_ERR_NULL_ARGUMENT);
    EXPECT(shapemend_job_reached_frame_edge(job, &reached), SHAPEMEND_OK);
    CHECK(reached == 0 || reached == 1);
    EXPECT(shapemend_job_infer(NULL, NULL, NULL), SHAPEMEND_ERR_NULL_ARGUMENT);
    EXPECT(shapemend_job_ttt(NULL, NULL, NULL), SHAPEMEND_ERR_NULL_ARGUMENT);
    EXPECT(shapemend_job_run(NULL, NULL, NULL), SHAPEMEND_ERR_NULL_ARGUMENT);
    shapemend_job_free(job);

    /* A clearance that swallows the restoration leaves nothing: an empty result. */
    EXPECT(shapemend_model_load(model_path, &model), SHAPEMEND_OK);
    EXPECT(shapemend_options_new(&options), SHAPEMEND_OK);
    EXPECT(shapemend_options_set_int(options, SHAPEMEND_OPT_INFER_ITERATIONS, 10), SHAPEMEND_OK);
    EXPECT(shapemend_options_set_int(options, SHAPEMEND_OPT_TTT_ITERATIONS, 0), SHAPEMEND_OK);
    EXPECT(shapemend_options_set_int(options, SHAPEMEND_OPT_POINTS_PER_ITERATION, 256), SHAPEMEND_OK);
    EXPECT(shapemend_options_set_int(options, SHAPEMEND_OPT_GRID_RESOLUTION, 17), SHAPEMEND_OK);
    EXPECT(shapemend_options_set_float(options, SHAPEMEND_OPT_CLEARANCE, -1e6), SHAPEMEND_OK);
    job = NULL;
    EXPECT(shapemend_job_new(model, options, &job), SHAPEMEND_OK);
    EXPECT(shapemend_job_set_fractured_occupancy(job, sample_xyz, sample_occupancy, SAMPLES), SHAPEMEND_OK);
    EXPECT(shapemend_job_infer(job, NULL, NULL), SHAPEMEND_OK);
    EXPECT(shapemend_job_extract_mesh(job, SHAPEMEND_PART_RESTORATION, NULL, NULL, &m), SHAPEMEND_ERR_EMPTY_RESULT);
    CHECK(m == MESH_SENTINEL);
    shapemend_job_free(job);
    shapemend_options_free(options);
    shapemend_model_free(model);
}

int main(int argc, char **argv) {
    if (argc != 3) {
        fprintf(stderr, "usage: %s MODEL.smm SCRATCH_DIR\n", argv[0]);
        return 2;
    }
    status_strings();
    options_errors();
    mesh_errors(argv[2]);
    model_errors(argv[1], argv[2]);
    job_errors(argv[1]);

    /* _free(NULL) and cancel(NULL) are no-ops. */
    shapemend_options_free(NULL);
    shapemend_model_free(NULL);
    shapemend_mesh_free(NULL);
    shapemend_job_free(NULL);
    shapemend_job_cancel(NULL);

    printf("%s: %d checks, %d failures\n", argv[0], checks, failures);
    return failures == 0 ? 0 : 1;
}
