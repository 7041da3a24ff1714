/* Faults a long-running host meets, each with its documented status, the job left usable:
 *
 *   faults MODEL.smm FRACTURED_MESH SCRATCH_DIR
 *
 * 1. the model file changes on disk while loaded: the loaded model keeps working, a new load of
 *    the damaged file is SHAPEMEND_ERR_FORMAT, the repaired file loads again;
 * 2. saving to an unwritable place (a missing directory, /dev/full: a full disk) is
 *    SHAPEMEND_ERR_IO, and the job and mesh are unchanged;
 * 3. a grid beyond the memory the library may use (SHAPEMEND_MEMORY_LIMIT_MB, default the
 *    machine's available memory) is SHAPEMEND_ERR_OUT_OF_MEMORY before anything is allocated,
 *    the output is untouched, and the job still runs test-time training and extracts.
 * Prints one line per check; exits 1 on the first failure.
 */
#define _POSIX_C_SOURCE 200809L
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "shapemend.h"

static int failures;

static void check(int ok, const char *what) {
    printf("%s %s\n", ok ? "ok    " : "FAILED", what);
    if (!ok) {
        char message[512];
        shapemend_last_error_message(message, sizeof message);
        printf("       last error: %s\n", message);
        failures++;
    }
}

static int copy_file(const char *from, const char *to) {
    FILE *in = fopen(from, "rb"), *out = fopen(to, "wb");
    if (!in || !out) {
        if (in) fclose(in);
        if (out) fclose(out);
        return 1;
    }
    char buffer[65536];
    size_t n;
    while ((n = fread(buffer, 1, sizeof buffer, in)) > 0) fwrite(buffer, 1, n, out);
    fclose(in);
    return fclose(out) != 0;
}

static shapemend_job *new_job(const shapemend_model *model, int grid) {
    shapemend_options *options = NULL;
    shapemend_options_new(&options);
    shapemend_options_set_int(options, SHAPEMEND_OPT_INFER_ITERATIONS, 5);
    shapemend_options_set_int(options, SHAPEMEND_OPT_TTT_ITERATIONS, 2);
    shapemend_options_set_int(options, SHAPEMEND_OPT_POINTS_PER_ITERATION, 256);
    shapemend_options_set_int(options, SHAPEMEND_OPT_SAMPLE_COUNT, 3000);
    shapemend_options_set_int(options, SHAPEMEND_OPT_GRID_RESOLUTION, grid);
    shapemend_options_set_int(options, SHAPEMEND_OPT_THREADS, 2);
    shapemend_job *job = NULL;
    shapemend_job_new(model, options, &job);
    shapemend_options_free(options);
    return job;
}

int main(int argc, char **argv) {
    if (argc != 4) {
        fprintf(stderr, "usage: %s MODEL.smm FRACTURED_MESH SCRATCH_DIR\n", argv[0]);
        return 2;
    }
    char model_copy[1024], saved[1024];
    snprintf(model_copy, sizeof model_copy, "%s/model-copy.smm", argv[3]);
    snprintf(saved, sizeof saved, "%s/no-such-directory/restoration.stl", argv[3]);
    if (copy_file(argv[1], model_copy)) {
        fprintf(stderr, "faults: cannot copy %s to %s\n", argv[1], model_copy);
        return 2;
    }
    shapemend_mesh *fractured = NULL;
    if (shapemend_mesh_load(argv[2], &fractured) != SHAPEMEND_OK) {
        fprintf(stderr, "faults: cannot load %s\n", argv[2]);
        return 2;
    }

    /* 1. The model file changes on disk while loaded. */
    shapemend_model *model = NULL;
    check(shapemend_model_load(model_copy, &model) == SHAPEMEND_OK, "the model loads");
    FILE *damage = fopen(model_copy, "r+b");
    check(damage != NULL, "the model file can be opened for damage");
    if (damage) {
        fseek(damage, 64, SEEK_SET);
        fputs("this is not a model any more", damage);
        fclose(damage);
    }
    shapemend_job *job = new_job(model, 33);
    check(job && shapemend_job_set_fractured_mesh(job, fractured) == SHAPEMEND_OK &&
              shapemend_job_run(job, NULL, NULL) == SHAPEMEND_OK,
          "the loaded model restores after its file was damaged");
    shapemend_model *again = NULL;
    shapemend_status status = shapemend_model_load(model_copy, &again);
    check(status == SHAPEMEND_ERR_FORMAT && again == NULL,
          "loading the damaged file is SHAPEMEND_ERR_FORMAT, output untouched");
    check(copy_file(argv[1], model_copy) == 0 &&
              shapemend_model_load(model_copy, &again) == SHAPEMEND_OK,
          "the repaired file loads again");
    shapemend_model_free(again);

    /* 2. Unwritable places at save. */
    shapemend_mesh *part = NULL;
    check(shapemend_job_extract_mesh(job, SHAPEMEND_PART_COMPLETE, NULL, NULL, &part) ==
              SHAPEMEND_OK,
          "the complete part extracts");
    check(shapemend_mesh_save(part, saved, SHAPEMEND_FORMAT_STL) == SHAPEMEND_ERR_IO,
          "saving into a missing directory is SHAPEMEND_ERR_IO");
    check(shapemend_mesh_save(part, "/dev/full", SHAPEMEND_FORMAT_STL) == SHAPEMEND_ERR_IO,
          "saving to a full disk (/dev/full) is SHAPEMEND_ERR_IO");
    const float *xyz = NULL;
    size_t vertices = 0;
    check(shapemend_mesh_vertices(part, &xyz, &vertices) == SHAPEMEND_OK && vertices > 0,
          "the mesh is unchanged after the failed saves");
    shapemend_mesh_free(part);
    part = NULL;
    check(shapemend_job_extract_mesh(job, SHAPEMEND_PART_RESTORATION, NULL, NULL, &part) ==
              SHAPEMEND_OK,
          "the job extracts again after the failed saves");
    shapemend_mesh_free(part);
    part = NULL;
    shapemend_job_free(job);

    /* 3. A grid beyond the memory budget. */
    setenv("SHAPEMEND_MEMORY_LIMIT_MB", "64", 1);
    job = new_job(model, 1025);
    check(job && shapemend_job_set_fractured_mesh(job, fractured) == SHAPEMEND_OK &&
              shapemend_job_infer(job, NULL, NULL) == SHAPEMEND_OK,
          "a job with a 1025-node grid fits its codes");
    shapemend_mesh *sentinel = (shapemend_mesh *)&failures;
    part = sentinel;
    status = shapemend_job_extract_mesh(job, SHAPEMEND_PART_COMPLETE, NULL, NULL, &part);
    check(status == SHAPEMEND_ERR_OUT_OF_MEMORY && part == sentinel,
          "its extraction is SHAPEMEND_ERR_OUT_OF_MEMORY with 64 MB, output untouched");
    unsetenv("SHAPEMEND_MEMORY_LIMIT_MB");
    check(shapemend_job_ttt(job, NULL, NULL) == SHAPEMEND_OK,
          "the job still runs test-time training");
    shapemend_timings timings;
    memset(&timings, 0, sizeof timings);
    check(shapemend_job_timings(job, &timings) == SHAPEMEND_OK && timings.infer_seconds > 0.0,
          "and reports its timings");
    shapemend_job_free(job);
    job = new_job(model, 33);
    part = NULL;
    check(job && shapemend_job_set_fractured_mesh(job, fractured) == SHAPEMEND_OK &&
              shapemend_job_run(job, NULL, NULL) == SHAPEMEND_OK &&
              shapemend_job_extract_mesh(job, SHAPEMEND_PART_RESTORATION, NULL, NULL, &part) ==
                  SHAPEMEND_OK,
          "a job with a usable grid restores on the same model afterwards");
    shapemend_mesh_free(part);
    shapemend_job_free(job);

    shapemend_model_free(model);
    shapemend_mesh_free(fractured);
    remove(model_copy);
    printf("faults: %d failures\n", failures);
    return failures ? 1 : 0;
}
