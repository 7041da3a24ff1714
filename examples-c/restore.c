/* restore: restores a broken object end to end through the shapemend C API.
 *
 *   restore MODEL.smm FRACTURED_MESH OUT_PREFIX [options]
 *
 * Loads the model and the fractured mesh, hands the mesh to the library from the host's own
 * vertex structure (as a CAD host would, with a non-zero stride), runs the latent fit and
 * test-time training with a text progress bar, and writes the restoration as OUT_PREFIX.stl
 * and OUT_PREFIX.3mf. Ctrl-C cancels cleanly: the signal handler only sets a flag, and the
 * progress callback returns non-zero when it sees it. Prints the time of each stage.
 *
 * Options (all optional; the library's defaults are the interactive CPU settings):
 *   --max-steps N     cancel after N progress reports (as Ctrl-C would)
 *   --iterations N    latent-fit iterations          --ttt N         test-time training steps
 *   --points N        points per iteration           --resolution N  extraction grid nodes per axis
 *   --samples N       samples drawn from the mesh    --threads N     worker threads (0 = all)
 *   --up X|Y|Z        the mesh's up axis             --clearance F   restoration offset (mesh units)
 *   --seed N          seed of the restore            --complete      also write OUT_PREFIX-complete.stl
 *
 * Exit status: 0 restored, 1 error, 2 usage, 3 cancelled by --max-steps, 130 cancelled by Ctrl-C.
 */
#include <shapemend.h>

#include <math.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

/* A host's own vertex layout: position, normal and a selection flag, 28 bytes apart. */
typedef struct host_vertex {
    float position[3];
    float normal[3];
    uint32_t selected;
} host_vertex;

static volatile sig_atomic_t interrupted = 0;

static void on_sigint(int signal_number) {
    (void)signal_number;
    interrupted = 1;
}

typedef struct progress_state {
    unsigned long reports;
    unsigned long max_steps; /* 0 = no limit */
    int limit_hit;
    uint32_t last_stage;
    uint32_t last_step;
} progress_state;

static const char *stage_name(uint32_t stage) {
    switch (stage) {
    case SHAPEMEND_STAGE_SAMPLING: return "sampling";
    case SHAPEMEND_STAGE_INFER: return "infer";
    case SHAPEMEND_STAGE_TTT: return "ttt";
    case SHAPEMEND_STAGE_EXTRACT: return "extract";
    default: return "?";
    }
}

/* Draws "stage [#####-----] step/total loss" on one line; returns non-zero to cancel. */
static int32_t on_progress(void *userdata, const shapemend_progress *progress) {
    progress_state *state = userdata;
    state->reports++;
    state->last_stage = progress->stage;
    state->last_step = progress->step;
    const int width = 30;
    uint32_t total = progress->total_steps ? progress->total_steps : 1;
    int filled = (int)((uint64_t)(progress->step + 1) * (uint64_t)width / total);
    if (filled > width) filled = width;
    char bar[64];
    memset(bar, '#', (size_t)filled);
    memset(bar + filled, '-', (size_t)(width - filled));
    bar[width] = '\0';
    /* Redrawing every report would flood a log; every few steps and the last one suffice. */
    if (progress->step % 10 == 0 || progress->step + 1 >= progress->total_steps) {
        if (!isnan(progress->loss)) {
            fprintf(stderr, "\r%-8s [%s] %5u/%-5u loss %.5f ", stage_name(progress->stage), bar,
                    progress->step + 1, progress->total_steps, (double)progress->loss);
        } else {
            fprintf(stderr, "\r%-8s [%s] %5u/%-5u             ", stage_name(progress->stage), bar,
                    progress->step + 1, progress->total_steps);
        }
        if (progress->step + 1 >= progress->total_steps) fputc('\n', stderr);
    }
    if (interrupted) return 1;
    if (state->max_steps && state->reports >= state->max_steps) {
        state->limit_hit = 1;
        return 1;
    }
    return 0;
}

static void print_error(const char *what, shapemend_status status) {
    char message[512];
    size_t length = shapemend_last_error_message(message, sizeof message);
    fprintf(stderr, "\n%s failed: %s (%u)%s%s%s\n", what, shapemend_status_str(status), status,
            length ? ": " : "", length ? message : "", length >= sizeof message ? "..." : "");
}

static int parse_count(const char *text, long long *value) {
    char *end = NULL;
    *value = strtoll(text, &end, 10);
    return end != text && *end == '\0';
}

static void usage(const char *program) {
    fprintf(stderr,
            "usage: %s MODEL.smm FRACTURED_MESH OUT_PREFIX [--max-steps N] [--iterations N] [--ttt N]\n"
            "       [--points N] [--resolution N] [--samples N] [--threads N] [--up X|Y|Z]\n"
            "       [--clearance F] [--seed N] [--complete]\n",
            program);
}

int main(int argc, char **argv) {
    signal(SIGINT, on_sigint);
    if (argc < 4) {
        usage(argv[0]);
        return 2;
    }
    if (shapemend_abi_version() != SHAPEMEND_ABI_VERSION) {
        fprintf(stderr, "header and library ABI versions differ\n");
        return 1;
    }
    const char *model_path = argv[1], *mesh_path = argv[2], *prefix = argv[3];

    shapemend_options *options = NULL;
    shapemend_status status = shapemend_options_new(&options);
    if (status != SHAPEMEND_OK) {
        print_error("options", status);
        return 1;
    }
    progress_state state = {0};
    int write_complete = 0;
    for (int i = 4; i < argc; i++) {
        static const struct { const char *flag; uint32_t key; } int_flags[] = {
            {"--iterations", SHAPEMEND_OPT_INFER_ITERATIONS}, {"--ttt", SHAPEMEND_OPT_TTT_ITERATIONS},
            {"--points", SHAPEMEND_OPT_POINTS_PER_ITERATION}, {"--resolution", SHAPEMEND_OPT_GRID_RESOLUTION},
            {"--samples", SHAPEMEND_OPT_SAMPLE_COUNT},        {"--threads", SHAPEMEND_OPT_THREADS},
            {"--seed", SHAPEMEND_OPT_SEED},
        };
        int handled = 0;
        long long value = 0;
        if (strcmp(argv[i], "--complete") == 0) {
            write_complete = 1;
            continue;
        }
        if (i + 1 >= argc) {
            usage(argv[0]);
            shapemend_options_free(options);
            return 2;
        }
        const char *argument = argv[i + 1];
        for (size_t k = 0; k < sizeof int_flags / sizeof int_flags[0]; k++) {
            if (strcmp(argv[i], int_flags[k].flag) == 0) {
                if (!parse_count(argument, &value)) break;
                status = shapemend_options_set_int(options, int_flags[k].key, value);
                handled = 1;
            }
        }
        if (strcmp(argv[i], "--max-steps") == 0 && parse_count(argument, &value) && value > 0) {
            state.max_steps = (unsigned long)value;
            status = SHAPEMEND_OK;
            handled = 1;
        } else if (strcmp(argv[i], "--up") == 0 && argument[0] && !argument[1]) {
            const char *axes = "XYZ", *found = strchr(axes, argument[0] & ~0x20);
            status = shapemend_options_set_int(options, SHAPEMEND_OPT_UP_AXIS, found ? found - axes : 99);
            handled = 1;
        } else if (strcmp(argv[i], "--clearance") == 0) {
            char *end = NULL;
            double clearance = strtod(argument, &end);
            status = end != argument && *end == '\0'
                         ? shapemend_options_set_float(options, SHAPEMEND_OPT_CLEARANCE, clearance)
                         : SHAPEMEND_ERR_INVALID_ARGUMENT;
            handled = 1;
        }
        if (!handled) {
            usage(argv[0]);
            shapemend_options_free(options);
            return 2;
        }
        if (status != SHAPEMEND_OK) {
            print_error(argv[i], status);
            shapemend_options_free(options);
            return 2;
        }
        i++;
    }

    int exit_code = 1;
    shapemend_model *model = NULL;
    shapemend_mesh *loaded = NULL, *fractured = NULL, *restoration = NULL, *complete = NULL;
    shapemend_job *job = NULL;
    host_vertex *host = NULL;

    if ((status = shapemend_model_load(model_path, &model)) != SHAPEMEND_OK) {
        print_error("loading the model", status);
        goto done;
    }
    printf("shapemend %s, model of class \"%s\"\n", shapemend_version_string(), shapemend_model_class_name(model));
    if ((status = shapemend_mesh_load(mesh_path, &loaded)) != SHAPEMEND_OK) {
        print_error("loading the fractured mesh", status);
        goto done;
    }

    /* Copy the mesh into the host's structure, then pass it back as a host would: the library
     * reads positions 28 bytes apart and copies what it keeps. */
    const float *xyz = NULL;
    const uint32_t *indices = NULL;
    size_t vertex_count = 0, index_count = 0;
    shapemend_mesh_vertices(loaded, &xyz, &vertex_count);
    shapemend_mesh_indices(loaded, &indices, &index_count);
    host = calloc(vertex_count, sizeof *host);
    if (!host) {
        fprintf(stderr, "out of memory\n");
        goto done;
    }
    for (size_t v = 0; v < vertex_count; v++) memcpy(host[v].position, xyz + 3 * v, sizeof host[v].position);
    status = shapemend_mesh_from_arrays(host[0].position, vertex_count, sizeof *host, indices, index_count, &fractured);
    if (status != SHAPEMEND_OK) {
        print_error("mesh from host arrays", status);
        goto done;
    }
    printf("%s: %zu vertices, %zu triangles (passed with a %zu-byte stride)\n", mesh_path, vertex_count,
           index_count / 3, sizeof *host);

    if ((status = shapemend_job_new(model, options, &job)) != SHAPEMEND_OK) {
        print_error("creating the job", status);
        goto done;
    }
    if ((status = shapemend_job_set_fractured_mesh(job, fractured)) != SHAPEMEND_OK) {
        print_error("setting the fractured mesh", status);
        goto done;
    }
    status = shapemend_job_run(job, on_progress, &state);
    if (status == SHAPEMEND_OK) {
        status = shapemend_job_extract_mesh(job, SHAPEMEND_PART_RESTORATION, on_progress, &state, &restoration);
    }
    if (status == SHAPEMEND_CANCELLED) {
        fprintf(stderr, "\ncancelled in %s at step %u (%lu progress reports)%s\n", stage_name(state.last_stage),
                state.last_step + 1, state.reports, interrupted ? " by Ctrl-C" : " by --max-steps");
        exit_code = interrupted ? 130 : state.limit_hit ? 3 : 1;
        goto done;
    }
    if (status != SHAPEMEND_OK) {
        print_error("restoring", status);
        goto done;
    }

    size_t restored_vertices = 0;
    shapemend_mesh_vertices(restoration, &xyz, &restored_vertices);
    shapemend_mesh_indices(restoration, &indices, &index_count);
    printf("restoration: %zu vertices, %zu triangles\n", restored_vertices, index_count / 3);
    static const struct { const char *extension; uint32_t format; } outputs[] = {
        {".stl", SHAPEMEND_FORMAT_STL},
        {".3mf", SHAPEMEND_FORMAT_3MF},
    };
    for (size_t k = 0; k < 2; k++) {
        char path[4096];
        snprintf(path, sizeof path, "%s%s", prefix, outputs[k].extension);
        if ((status = shapemend_mesh_save(restoration, path, outputs[k].format)) != SHAPEMEND_OK) {
            print_error(path, status);
            goto done;
        }
        printf("wrote %s\n", path);
    }
    if (write_complete) {
        char path[4096];
        snprintf(path, sizeof path, "%s-complete.stl", prefix);
        status = shapemend_job_extract_mesh(job, SHAPEMEND_PART_COMPLETE, on_progress, &state, &complete);
        if (status == SHAPEMEND_OK) status = shapemend_mesh_save(complete, path, SHAPEMEND_FORMAT_AUTO);
        if (status != SHAPEMEND_OK) {
            print_error("the complete shape", status);
            goto done;
        }
        printf("wrote %s\n", path);
    }

    shapemend_timings timings;
    if (shapemend_job_timings(job, &timings) == SHAPEMEND_OK) {
        printf("timings: sampling %.2f s, infer %.2f s, ttt %.2f s, extract %.2f s\n", timings.sampling_seconds,
               timings.infer_seconds, timings.ttt_seconds, timings.extract_seconds);
    }
    int32_t reached = 0;
    if (shapemend_job_reached_frame_edge(job, &reached) == SHAPEMEND_OK && reached) {
        fprintf(stderr, "warning: the predicted shape reaches the edge of the model's frame: the break is larger "
                        "than the model was trained for (try a large-break model)\n");
    }
    exit_code = 0;

done:
    shapemend_mesh_free(complete);
    shapemend_mesh_free(restoration);
    shapemend_job_free(job);
    shapemend_mesh_free(fractured);
    shapemend_mesh_free(loaded);
    shapemend_model_free(model);
    shapemend_options_free(options);
    free(host);
    return exit_code;
}
