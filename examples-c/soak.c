/* Soak test of the C API inside one long-lived process, as a plugin lives in its host.
 *
 *   soak MODEL.smm FRACTURED_MESH [--jobs N] [--workers T] [--reload-every K] [--iterations I]
 *        [--ttt S] [--grid G] [--samples N] [--points P] [--seed S] [--max-heap-growth H]
 *        [--max-growth F]
 *
 * T worker threads (default 4) run N jobs (default 500) on one shared model: even jobs restore the
 * mesh (a fresh mesh handle per job, from arrays), odd jobs occupancy samples of a broken sphere.
 * Every job extracts all three parts. A third of the jobs is cancelled: half by their progress
 * callback at a random step, half by a canceller thread calling shapemend_job_cancel while the job
 * runs; a cancelled job is then run again to completion (it must stay usable). Options, meshes and
 * jobs are freed in varying orders, and the model is reloaded (and the old handle freed while
 * jobs still use it) every K jobs (default 100). Every status is checked against the contract of
 * docs/C_API.md. Workers pause at a barrier every 50 jobs, where the memory held between jobs is
 * measured. It fails if any status was unexpected, or if the live heap (bytes in allocations not
 * yet freed, from mallinfo2) after the last job exceeds that after job 50 by more than H KiB
 * (--max-heap-growth, default 32: 73 bytes a job over 450 jobs). The RSS is printed but not
 * judged: what the allocator keeps resident between jobs moved by 10 MB from run to run with no
 * byte leaked. glibc's per-thread caches count as live, so the soak runs itself with them off.
 * Without mallinfo2 (not glibc) it falls back to the RSS: it fails if both the peak RSS and the
 * RSS between jobs grew by more than F (--max-growth, default 0.05).
 */
#define _GNU_SOURCE
#include <math.h>
#include <pthread.h>
#include <stdatomic.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <unistd.h>

#include "shapemend.h"

#ifdef __GLIBC__
#include <malloc.h>
#endif

#define MAX_WORKERS 64

static struct {
    const char *model_path;
    int jobs, workers, reload_every, iterations, ttt, grid, samples, points;
    uint64_t seed;
    double max_growth;
    long max_heap_growth_kib;
} cfg = {NULL, 500, 4, 100, 3, 2, 17, 2000, 256, 1, 0.05, 32};

static pthread_mutex_t model_lock = PTHREAD_MUTEX_INITIALIZER;
static shapemend_model *model;

static float *mesh_xyz;
static size_t mesh_vertex_count;
static uint32_t *mesh_indices;
static size_t mesh_index_count;
static float *occ_xyz, *occ_value;
static size_t occ_count;

static atomic_int next_job, finished_jobs, reloads;
static atomic_int cancelled_by_callback, cancelled_by_thread, cancel_missed, reruns;
static atomic_int extracts_ok, extracts_empty, runs_empty, unexpected, late_cancels;
static long peak_rss_at_50 = -1, rss_at_50 = -1, rss_at_end = -1, heap_at_50 = -1, heap_at_end = -1;

/* Jobs per round: every worker waits at a barrier after each round, so the memory measured there
 * is what the library still holds between jobs, free of the peaks of whichever jobs happened to
 * overlap. Growth is judged from the first round to the last, so only runs of several rounds. */
#define ROUND 50
static int judges_growth(void) { return cfg.jobs > ROUND; }
static pthread_barrier_t round_barrier;

/* One slot per worker: the canceller thread cancels the slot's job while it runs. */
static struct slot {
    pthread_mutex_t lock;
    shapemend_job *job;
    int want_cancel;
} slots[MAX_WORKERS];
static atomic_int workers_done;

static uint64_t next_random(uint64_t *state) {
    /* splitmix64 */
    uint64_t z = (*state += 0x9E3779B97F4A7C15ull);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
    return z ^ (z >> 31);
}

/* A field of /proc/self/status in KiB ("VmHWM:" the peak RSS, "VmRSS:" the current), or -1. */
static long status_kib(const char *field) {
    FILE *f = fopen("/proc/self/status", "r");
    if (!f) return -1;
    char line[256];
    long kib = -1;
    size_t n = strlen(field);
    while (fgets(line, sizeof line, f))
        if (strncmp(line, field, n) == 0) kib = strtol(line + n, NULL, 10);
    fclose(f);
    return kib;
}

static long peak_rss_kib(void) { return status_kib("VmHWM:"); }

#if defined(__GLIBC__) && (__GLIBC__ > 2 || (__GLIBC__ == 2 && __GLIBC_MINOR__ >= 33))
#define HAVE_MALLINFO2 1
#endif

/* KiB in live heap allocations (all arenas plus mmapped blocks), or -1 where the C library
 * cannot say: unlike the RSS it does not move with what the allocator keeps resident. */
static long live_heap_kib(void) {
#ifdef HAVE_MALLINFO2
    struct mallinfo2 info = mallinfo2();
    return (long)((info.uordblks + info.hblkhd) / 1024);
#else
    return -1;
#endif
}

/* Chunks parked in glibc's per-thread caches count as allocated, and the caches of 4 workers and
 * the pool's threads fill over hundreds of jobs (+66 KiB in 450 jobs, +6 KiB with them off): a
 * run that judges the heap restarts itself once with the caches off, so it counts only what the
 * library holds. */
static void restart_without_thread_caches(char **argv) {
#ifdef HAVE_MALLINFO2
    const char *tunables = getenv("GLIBC_TUNABLES");
    if (!judges_growth() || (tunables && strstr(tunables, "glibc.malloc.tcache_count=0"))) return;
    char value[512];
    int length = snprintf(value, sizeof value, "%s%sglibc.malloc.tcache_count=0",
                          tunables ? tunables : "", tunables && *tunables ? ":" : "");
    /* A truncated value would lack the setting, and every restart would restart again. */
    if (length < 0 || (size_t)length >= sizeof value) {
        fprintf(stderr, "soak: GLIBC_TUNABLES too long to add the thread-cache setting\n");
        return;
    }
    setenv("GLIBC_TUNABLES", value, 1);
    fflush(stdout);
    execv("/proc/self/exe", argv);
    perror("soak: restarting with the thread caches off"); /* then go on with them on */
#else
    (void)argv;
#endif
}

/* Records a status outside `allowed` (a bit per status code) with the call that gave it. */
static int expect(shapemend_status got, unsigned allowed, const char *what, int job) {
    if (got < 32 && (allowed >> got) & 1u) return 0;
    char message[512];
    shapemend_last_error_message(message, sizeof message);
    fprintf(stderr, "job %d: %s gave %u (%s): %s\n", job, what, got, shapemend_status_str(got),
            message);
    atomic_fetch_add(&unexpected, 1);
    return 1;
}
#define BIT(s) (1u << (s))

struct callback_state {
    int cancel_at; /* callback step count at which to cancel; -1 never */
    int calls;
};

static int32_t on_progress(void *userdata, const shapemend_progress *progress) {
    struct callback_state *state = userdata;
    if (progress->struct_size < sizeof(shapemend_progress)) atomic_fetch_add(&unexpected, 1);
    return state->cancel_at >= 0 && state->calls++ >= state->cancel_at;
}

static void set_options(shapemend_options *options, int job) {
    const struct { uint32_t key; int64_t value; } ints[] = {
        {SHAPEMEND_OPT_THREADS, 1},
        {SHAPEMEND_OPT_SEED, job},
        {SHAPEMEND_OPT_INFER_ITERATIONS, cfg.iterations},
        {SHAPEMEND_OPT_TTT_ITERATIONS, cfg.ttt},
        {SHAPEMEND_OPT_POINTS_PER_ITERATION, cfg.points},
        {SHAPEMEND_OPT_GRID_RESOLUTION, cfg.grid},
        {SHAPEMEND_OPT_SAMPLE_COUNT, cfg.samples},
    };
    for (size_t i = 0; i < sizeof ints / sizeof ints[0]; i++)
        expect(shapemend_options_set_int(options, ints[i].key, ints[i].value), BIT(SHAPEMEND_OK),
               "options_set_int", job);
    /* Out-of-range values are refused and change nothing. */
    expect(shapemend_options_set_int(options, SHAPEMEND_OPT_GRID_RESOLUTION, 3),
           BIT(SHAPEMEND_ERR_INVALID_ARGUMENT), "options_set_int(grid 3)", job);
    expect(shapemend_options_set_float(options, SHAPEMEND_OPT_CLEARANCE, NAN),
           BIT(SHAPEMEND_ERR_INVALID_ARGUMENT), "options_set_float(NaN)", job);
}

static void reload_model(int job) {
    shapemend_model *fresh = NULL;
    if (expect(shapemend_model_load(cfg.model_path, &fresh), BIT(SHAPEMEND_OK), "model_load", job))
        return;
    pthread_mutex_lock(&model_lock);
    shapemend_model *old = model;
    model = fresh;
    pthread_mutex_unlock(&model_lock);
    /* Jobs made from the old handle keep running: they share its networks. */
    shapemend_model_free(old);
    atomic_fetch_add(&reloads, 1);
}

static void run_job(int job, struct slot *slot) {
    uint64_t rng = cfg.seed * 1000003u + (uint64_t)job;
    uint64_t r = next_random(&rng);
    int use_mesh = job % 2 == 0;
    int cancel_kind = (r % 3 == 0) ? (int)(1 + (r / 3) % 2) : 0; /* 1 callback, 2 thread */
    int free_options_early = (r >> 8) & 1, free_mesh_early = (r >> 9) & 1;
    int free_parts_after_job = (r >> 10) & 1;

    shapemend_options *options = NULL;
    expect(shapemend_options_new(&options), BIT(SHAPEMEND_OK), "options_new", job);
    set_options(options, job);
    shapemend_job *handle = NULL;
    pthread_mutex_lock(&model_lock);
    shapemend_status status = shapemend_job_new(model, options, &handle);
    pthread_mutex_unlock(&model_lock);
    if (free_options_early) shapemend_options_free(options);
    if (expect(status, BIT(SHAPEMEND_OK), "job_new", job)) {
        if (!free_options_early) shapemend_options_free(options);
        return;
    }

    /* Calls out of order are refused while the job has no input. */
    expect(shapemend_job_run(handle, NULL, NULL), BIT(SHAPEMEND_ERR_BAD_STATE), "run (no input)", job);

    shapemend_mesh *input = NULL;
    if (use_mesh) {
        expect(shapemend_mesh_from_arrays(mesh_xyz, mesh_vertex_count, 0, mesh_indices,
                                          mesh_index_count, &input),
               BIT(SHAPEMEND_OK), "mesh_from_arrays", job);
        status = shapemend_job_set_fractured_mesh(handle, input);
        if (free_mesh_early) {
            shapemend_mesh_free(input);
            input = NULL;
        }
    } else {
        status = shapemend_job_set_fractured_occupancy(handle, occ_xyz, occ_value, occ_count);
    }
    if (expect(status, BIT(SHAPEMEND_OK), "set_fractured", job)) goto done;

    struct callback_state callback = {-1, 0};
    if (cancel_kind == 1) callback.cancel_at = (int)(next_random(&rng) % (cfg.iterations + cfg.ttt));
    if (cancel_kind == 2) {
        pthread_mutex_lock(&slot->lock);
        slot->job = handle;
        slot->want_cancel = 1;
        pthread_mutex_unlock(&slot->lock);
    }
    status = shapemend_job_run(handle, on_progress, &callback);
    if (cancel_kind == 2) {
        pthread_mutex_lock(&slot->lock);
        slot->job = NULL;
        slot->want_cancel = 0;
        pthread_mutex_unlock(&slot->lock);
    }
    unsigned run_allowed = BIT(SHAPEMEND_OK) | BIT(SHAPEMEND_ERR_EMPTY_RESULT);
    if (cancel_kind) run_allowed |= BIT(SHAPEMEND_CANCELLED);
    if (expect(status, run_allowed, "run", job)) goto done;
    if (status == SHAPEMEND_ERR_EMPTY_RESULT) atomic_fetch_add(&runs_empty, 1);
    if (status == SHAPEMEND_CANCELLED) {
        atomic_fetch_add(cancel_kind == 1 ? &cancelled_by_callback : &cancelled_by_thread, 1);
        /* Cancelled in infer: the job is back to "has input"; in ttt: inferred with the flag
         * still set. Either way extraction refuses, and a new run completes. */
        shapemend_mesh *none = NULL;
        expect(shapemend_job_extract_mesh(handle, SHAPEMEND_PART_RESTORATION, NULL, NULL, &none),
               BIT(SHAPEMEND_ERR_BAD_STATE) | BIT(SHAPEMEND_CANCELLED), "extract after cancel", job);
        if (none) atomic_fetch_add(&unexpected, 1);
        status = shapemend_job_run(handle, NULL, NULL);
        if (expect(status, BIT(SHAPEMEND_OK) | BIT(SHAPEMEND_ERR_EMPTY_RESULT), "run again", job))
            goto done;
        atomic_fetch_add(&reruns, 1);
    } else if (cancel_kind) {
        atomic_fetch_add(&cancel_missed, 1);
    }

    shapemend_mesh *parts[3] = {NULL, NULL, NULL};
    for (uint32_t part = 0; part < 3; part++) {
        status = shapemend_job_extract_mesh(handle, part, NULL, NULL, &parts[part]);
        if (status == SHAPEMEND_CANCELLED && cancel_kind == 2) {
            /* The canceller's cancel landed after the run had returned: the flag is sticky until
             * the next run (C_API.md §6), which completes. */
            atomic_fetch_add(&late_cancels, 1);
            if (expect(shapemend_job_run(handle, NULL, NULL),
                       BIT(SHAPEMEND_OK) | BIT(SHAPEMEND_ERR_EMPTY_RESULT), "run after a late cancel",
                       job))
                continue;
            status = shapemend_job_extract_mesh(handle, part, NULL, NULL, &parts[part]);
        }
        if (expect(status, BIT(SHAPEMEND_OK) | BIT(SHAPEMEND_ERR_EMPTY_RESULT), "extract", job))
            continue;
        if (status == SHAPEMEND_OK) {
            const float *xyz = NULL;
            size_t count = 0;
            expect(shapemend_mesh_vertices(parts[part], &xyz, &count), BIT(SHAPEMEND_OK),
                   "mesh_vertices", job);
            if (count == 0 || xyz == NULL) atomic_fetch_add(&unexpected, 1);
            atomic_fetch_add(&extracts_ok, 1);
        } else {
            if (parts[part]) atomic_fetch_add(&unexpected, 1); /* outputs only on success */
            atomic_fetch_add(&extracts_empty, 1);
        }
    }
    if (!free_parts_after_job)
        for (int part = 0; part < 3; part++) shapemend_mesh_free(parts[part]);
    shapemend_job_free(handle);
    handle = NULL;
    if (free_parts_after_job) /* meshes do not depend on their job */
        for (int part = 0; part < 3; part++) shapemend_mesh_free(parts[part]);

done:
    shapemend_job_free(handle);
    shapemend_mesh_free(input);
    if (!free_options_early) shapemend_options_free(options);
}

/* RSS between rounds, with free memory handed back first. */
static long quiescent_rss_kib(void) {
#ifdef __GLIBC__
    malloc_trim(0);
#endif
    return status_kib("VmRSS:");
}

static void *worker(void *arg) {
    struct slot *slot = arg;
    for (int round = 0; round * ROUND < cfg.jobs; round++) {
        int end = (round + 1) * ROUND < cfg.jobs ? (round + 1) * ROUND : cfg.jobs;
        for (;;) {
            int job = atomic_fetch_add(&next_job, 1);
            if (job >= end) break;
            run_job(job, slot);
            if (cfg.reload_every > 0 && job % cfg.reload_every == cfg.reload_every - 1)
                reload_model(job);
            atomic_fetch_add(&finished_jobs, 1);
        }
        if (pthread_barrier_wait(&round_barrier) == PTHREAD_BARRIER_SERIAL_THREAD) {
            long rss = quiescent_rss_kib(), heap = live_heap_kib();
            if (round == 0) {
                rss_at_50 = rss;
                peak_rss_at_50 = peak_rss_kib();
                heap_at_50 = heap;
            }
            rss_at_end = rss;
            heap_at_end = heap;
            atomic_store(&next_job, end);
            if (end % 100 == 0 || end == cfg.jobs)
                printf("soak: %d jobs done, live heap %ld KiB, RSS between jobs %ld KiB, peak %ld KiB\n",
                       end, heap, rss, peak_rss_kib());
            fflush(stdout);
        }
        pthread_barrier_wait(&round_barrier);
    }
    atomic_fetch_add(&workers_done, 1);
    return NULL;
}

/* Cancels jobs that asked for it, after a short random delay, from this thread. */
static void *canceller(void *arg) {
    uint64_t rng = cfg.seed ^ 0xC0FFEEu;
    (void)arg;
    while (atomic_load(&workers_done) < cfg.workers) {
        for (int w = 0; w < cfg.workers; w++) {
            pthread_mutex_lock(&slots[w].lock);
            if (slots[w].want_cancel && next_random(&rng) % 4 == 0) {
                shapemend_job_cancel(slots[w].job);
                slots[w].want_cancel = 0;
            }
            pthread_mutex_unlock(&slots[w].lock);
        }
        struct timespec pause = {0, 2 * 1000 * 1000};
        nanosleep(&pause, NULL);
    }
    return NULL;
}

/* A unit sphere cut by the plane y = 0.3: samples on a grid, inside where kept. */
static void make_occupancy_input(void) {
    const int n = 24;
    occ_count = (size_t)n * n * n;
    occ_xyz = malloc(3 * occ_count * sizeof(float));
    occ_value = malloc(occ_count * sizeof(float));
    size_t i = 0;
    for (int a = 0; a < n; a++)
        for (int b = 0; b < n; b++)
            for (int c = 0; c < n; c++, i++) {
                float x = -1.2f + 2.4f * a / (n - 1), y = -1.2f + 2.4f * b / (n - 1),
                      z = -1.2f + 2.4f * c / (n - 1);
                occ_xyz[3 * i] = x, occ_xyz[3 * i + 1] = y, occ_xyz[3 * i + 2] = z;
                occ_value[i] = (x * x + y * y + z * z < 1.0f && y < 0.3f) ? 1.0f : 0.0f;
            }
}

static int load_mesh_arrays(const char *path) {
    shapemend_mesh *mesh = NULL;
    if (shapemend_mesh_load(path, &mesh) != SHAPEMEND_OK) {
        char message[512];
        shapemend_last_error_message(message, sizeof message);
        fprintf(stderr, "soak: %s: %s\n", path, message);
        return 1;
    }
    const float *xyz;
    const uint32_t *indices;
    shapemend_mesh_vertices(mesh, &xyz, &mesh_vertex_count);
    shapemend_mesh_indices(mesh, &indices, &mesh_index_count);
    mesh_xyz = malloc(3 * mesh_vertex_count * sizeof(float));
    mesh_indices = malloc(mesh_index_count * sizeof(uint32_t));
    memcpy(mesh_xyz, xyz, 3 * mesh_vertex_count * sizeof(float));
    memcpy(mesh_indices, indices, mesh_index_count * sizeof(uint32_t));
    shapemend_mesh_free(mesh);
    return 0;
}

int main(int argc, char **argv) {
    if (argc < 3) {
        fprintf(stderr, "usage: %s MODEL.smm FRACTURED_MESH [--jobs N] [--workers T] ...\n", argv[0]);
        return 2;
    }
    cfg.model_path = argv[1];
    for (int i = 3; i + 1 < argc; i += 2) {
        const char *flag = argv[i];
        long value = strtol(argv[i + 1], NULL, 10);
        if (!strcmp(flag, "--jobs")) cfg.jobs = (int)value;
        else if (!strcmp(flag, "--workers")) cfg.workers = (int)value;
        else if (!strcmp(flag, "--reload-every")) cfg.reload_every = (int)value;
        else if (!strcmp(flag, "--iterations")) cfg.iterations = (int)value;
        else if (!strcmp(flag, "--ttt")) cfg.ttt = (int)value;
        else if (!strcmp(flag, "--grid")) cfg.grid = (int)value;
        else if (!strcmp(flag, "--samples")) cfg.samples = (int)value;
        else if (!strcmp(flag, "--points")) cfg.points = (int)value;
        else if (!strcmp(flag, "--seed")) cfg.seed = (uint64_t)value;
        else if (!strcmp(flag, "--max-growth")) cfg.max_growth = strtod(argv[i + 1], NULL);
        else if (!strcmp(flag, "--max-heap-growth")) cfg.max_heap_growth_kib = value;
        else {
            fprintf(stderr, "soak: unknown flag %s\n", flag);
            return 2;
        }
    }
    if (cfg.workers < 1 || cfg.workers > MAX_WORKERS || cfg.jobs < 1) {
        fprintf(stderr, "soak: need 1..%d workers and at least one job\n", MAX_WORKERS);
        return 2;
    }
    restart_without_thread_caches(argv);
    if (load_mesh_arrays(argv[2])) return 1;
    make_occupancy_input();
    if (shapemend_model_load(cfg.model_path, &model) != SHAPEMEND_OK) {
        fprintf(stderr, "soak: cannot load %s\n", cfg.model_path);
        return 1;
    }

    struct timespec start, end;
    clock_gettime(CLOCK_MONOTONIC, &start);
    pthread_t threads[MAX_WORKERS], cancel_thread;
    for (int w = 0; w < cfg.workers; w++) pthread_mutex_init(&slots[w].lock, NULL);
    pthread_barrier_init(&round_barrier, NULL, (unsigned)cfg.workers);
    pthread_create(&cancel_thread, NULL, canceller, NULL);
    for (int w = 0; w < cfg.workers; w++) pthread_create(&threads[w], NULL, worker, &slots[w]);
    for (int w = 0; w < cfg.workers; w++) pthread_join(threads[w], NULL);
    pthread_join(cancel_thread, NULL);
    clock_gettime(CLOCK_MONOTONIC, &end);
    long peak_end = peak_rss_kib();
    shapemend_model_free(model);

    double seconds = (double)(end.tv_sec - start.tv_sec) + (end.tv_nsec - start.tv_nsec) * 1e-9;
    int cancelled = atomic_load(&cancelled_by_callback) + atomic_load(&cancelled_by_thread);
    printf("soak: %d jobs on %d workers in %.1f s, %d model reloads\n", cfg.jobs, cfg.workers,
           seconds, atomic_load(&reloads));
    printf("soak: cancelled %d (%d by callback, %d from the canceller thread; %d cancels came "
           "after the run ended, %d of them sticky until a new run), all %d re-run to the end\n",
           cancelled, atomic_load(&cancelled_by_callback), atomic_load(&cancelled_by_thread),
           atomic_load(&cancel_missed), atomic_load(&late_cancels), atomic_load(&reruns));
    printf("soak: %d parts extracted, %d empty; %d runs empty; %d unexpected statuses\n",
           atomic_load(&extracts_ok), atomic_load(&extracts_empty), atomic_load(&runs_empty),
           atomic_load(&unexpected));
    int failed = atomic_load(&unexpected) > 0 || atomic_load(&reruns) != cancelled;
    if (judges_growth() && rss_at_50 > 0 && rss_at_end > 0) {
        double growth = (double)rss_at_end / (double)rss_at_50 - 1.0;
        double peak_growth = (double)peak_end / (double)peak_rss_at_50 - 1.0;
        printf("soak: peak RSS %ld KiB after job %d, %ld KiB after the last (%+.1f %%); RSS between "
               "jobs %ld KiB after job %d, %ld KiB after the last (%+.1f %%)\n",
               peak_rss_at_50, ROUND, peak_end, 100.0 * peak_growth, rss_at_50, ROUND, rss_at_end,
               100.0 * growth);
        if (heap_at_50 >= 0 && heap_at_end >= 0) {
            long heap_growth = heap_at_end - heap_at_50;
            printf("soak: live heap between jobs %ld KiB after job %d, %ld KiB after the last (%+ld "
                   "KiB, %.0f bytes a job; limit %ld KiB)\n",
                   heap_at_50, ROUND, heap_at_end, heap_growth,
                   1024.0 * (double)heap_growth / (double)(cfg.jobs - ROUND),
                   cfg.max_heap_growth_kib);
            if (heap_growth > cfg.max_heap_growth_kib) {
                printf("soak: the live heap grew by more than %ld KiB\n", cfg.max_heap_growth_kib);
                failed = 1;
            }
        } else if (peak_growth > cfg.max_growth && growth > cfg.max_growth) {
            /* A leak raises both; either alone moves with which jobs happened to overlap. */
            printf("soak: the RSS grew by more than %.1f %%\n", 100.0 * cfg.max_growth);
            failed = 1;
        }
    }
    free(mesh_xyz);
    free(mesh_indices);
    free(occ_xyz);
    free(occ_value);
    printf("soak: %s\n", failed ? "FAILED" : "passed");
    return failed;
}
