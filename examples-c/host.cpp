// host: a C++17 host of the shapemend C API with small RAII wrappers.
//
//   host MODEL.smm FRACTURED_MESH OUT.stl [CANCEL_AFTER_STEPS]
//
// Handles live in std::unique_ptr with the library's _free functions as deleters; every failing
// status becomes a shapemend::error carrying the status and the library's last error message.
// A job runs on a std::thread; the main thread waits until the job has reported
// CANCEL_AFTER_STEPS progress steps (default 5), cancels it with shapemend_job_cancel and checks
// that the run ends with SHAPEMEND_CANCELLED. Then the same job runs again to the end and its
// complete shape is written to OUT.stl. Exit status 0 on success.
#include <shapemend.h>

#include <atomic>
#include <condition_variable>
#include <cstdio>
#include <cstdlib>
#include <memory>
#include <mutex>
#include <stdexcept>
#include <string>
#include <thread>
#include <utility>

namespace shapemend {

// A failed call: the status and the library's message for it.
class error : public std::runtime_error {
public:
    error(const std::string &what, shapemend_status status)
        : std::runtime_error(what + ": " + shapemend_status_str(status) + " (" + std::to_string(status) + ")" +
                             last_message()),
          status_(status) {}

    shapemend_status status() const noexcept { return status_; }

private:
    static std::string last_message() {
        // Ask for the length first, then copy the whole message.
        size_t length = shapemend_last_error_message(nullptr, 0);
        if (length == 0) return "";
        std::string message(length + 1, '\0');
        shapemend_last_error_message(message.data(), message.size());
        message.resize(length);
        return ": " + message;
    }

    shapemend_status status_;
};

inline void check(shapemend_status status, const char *what) {
    if (status != SHAPEMEND_OK) throw error(what, status);
}

struct model_deleter {
    void operator()(shapemend_model *m) const noexcept { shapemend_model_free(m); }
};
struct options_deleter {
    void operator()(shapemend_options *o) const noexcept { shapemend_options_free(o); }
};
struct mesh_deleter {
    void operator()(shapemend_mesh *m) const noexcept { shapemend_mesh_free(m); }
};
struct job_deleter {
    void operator()(shapemend_job *j) const noexcept { shapemend_job_free(j); }
};

using model_ptr = std::unique_ptr<shapemend_model, model_deleter>;
using options_ptr = std::unique_ptr<shapemend_options, options_deleter>;
using mesh_ptr = std::unique_ptr<shapemend_mesh, mesh_deleter>;
using job_ptr = std::unique_ptr<shapemend_job, job_deleter>;

inline model_ptr load_model(const std::string &path) {
    shapemend_model *raw = nullptr;
    check(shapemend_model_load(path.c_str(), &raw), "loading the model");
    return model_ptr(raw);
}

inline mesh_ptr load_mesh(const std::string &path) {
    shapemend_mesh *raw = nullptr;
    check(shapemend_mesh_load(path.c_str(), &raw), "loading the mesh");
    return mesh_ptr(raw);
}

inline options_ptr make_options() {
    shapemend_options *raw = nullptr;
    check(shapemend_options_new(&raw), "creating options");
    return options_ptr(raw);
}

inline job_ptr make_job(const shapemend_model &model, const shapemend_options *options) {
    shapemend_job *raw = nullptr;
    check(shapemend_job_new(&model, options, &raw), "creating the job");
    return job_ptr(raw);
}

inline mesh_ptr extract(shapemend_job &job, uint32_t part) {
    shapemend_mesh *raw = nullptr;
    check(shapemend_job_extract_mesh(&job, part, nullptr, nullptr, &raw), "extracting");
    return mesh_ptr(raw);
}

} // namespace shapemend

namespace {

// Shared between the worker's progress callback and the main thread.
struct cancel_handshake {
    unsigned long cancel_after = 5;
    std::atomic<unsigned long> steps{0};
    std::mutex mutex;
    std::condition_variable changed;
    bool reached = false;   // the worker reported cancel_after steps
    bool cancelled = false; // the main thread called shapemend_job_cancel
};

// Runs on the worker thread (the thread that called shapemend_job_run). At the chosen step it
// tells the main thread and waits until that thread has cancelled, so the test is
// deterministic: the library must then stop at this step although the callback says "go on".
extern "C" int32_t on_progress(void *userdata, const shapemend_progress *progress) {
    auto *handshake = static_cast<cancel_handshake *>(userdata);
    if (progress->struct_size < sizeof(shapemend_progress)) return 1;
    unsigned long steps = ++handshake->steps;
    if (steps == handshake->cancel_after) {
        std::unique_lock<std::mutex> lock(handshake->mutex);
        handshake->reached = true;
        handshake->changed.notify_all();
        handshake->changed.wait(lock, [&] { return handshake->cancelled; });
    }
    return 0;
}

} // namespace

int main(int argc, char **argv) {
    if (argc < 4 || argc > 5) {
        std::fprintf(stderr, "usage: %s MODEL.smm FRACTURED_MESH OUT.stl [CANCEL_AFTER_STEPS]\n", argv[0]);
        return 2;
    }
    try {
        auto model = shapemend::load_model(argv[1]);
        auto fractured = shapemend::load_mesh(argv[2]);
        auto options = shapemend::make_options();
        // Small settings: this program shows the threading, not the quality.
        const std::pair<uint32_t, int64_t> settings[] = {
            {SHAPEMEND_OPT_THREADS, 2},          {SHAPEMEND_OPT_INFER_ITERATIONS, 15},
            {SHAPEMEND_OPT_TTT_ITERATIONS, 2},   {SHAPEMEND_OPT_POINTS_PER_ITERATION, 256},
            {SHAPEMEND_OPT_GRID_RESOLUTION, 33}, {SHAPEMEND_OPT_SAMPLE_COUNT, 3000},
        };
        for (const auto &[key, value] : settings) {
            shapemend::check(shapemend_options_set_int(options.get(), key, value), "setting an option");
        }
        auto job = shapemend::make_job(*model, options.get());
        shapemend::check(shapemend_job_set_fractured_mesh(job.get(), fractured.get()), "setting the input");

        cancel_handshake handshake;
        if (argc == 5) handshake.cancel_after = std::strtoul(argv[4], nullptr, 10);
        if (handshake.cancel_after == 0) handshake.cancel_after = 1;

        shapemend_status worker_status = SHAPEMEND_OK;
        std::thread worker([&] {
            worker_status = shapemend_job_run(job.get(), on_progress, &handshake);
            // A run that ends before the chosen step must not leave the main thread waiting.
            std::lock_guard<std::mutex> lock(handshake.mutex);
            handshake.reached = true;
            handshake.changed.notify_all();
        });
        {
            std::unique_lock<std::mutex> lock(handshake.mutex);
            handshake.changed.wait(lock, [&] { return handshake.reached; });
            shapemend_job_cancel(job.get()); // from another thread than the one running the job
            handshake.cancelled = true;
            handshake.changed.notify_all();
        }
        worker.join();
        if (worker_status != SHAPEMEND_CANCELLED) {
            std::fprintf(stderr, "FAIL: the cancelled run returned %u (%s), not SHAPEMEND_CANCELLED\n", worker_status,
                         shapemend_status_str(worker_status));
            return 1;
        }
        if (handshake.steps != handshake.cancel_after) {
            std::fprintf(stderr, "FAIL: %lu progress steps after a cancel at step %lu\n", handshake.steps.load(),
                         handshake.cancel_after);
            return 1;
        }
        std::printf("cancelled from the main thread after %lu steps: %s\n", handshake.steps.load(),
                    shapemend_status_str(worker_status));

        // A cancelled job runs again.
        shapemend::check(shapemend_job_run(job.get(), nullptr, nullptr), "the second run");
        auto complete = shapemend::extract(*job, SHAPEMEND_PART_COMPLETE);
        shapemend::check(shapemend_mesh_save(complete.get(), argv[3], SHAPEMEND_FORMAT_AUTO), "saving");
        std::printf("ran again and wrote the complete shape to %s\n", argv[3]);

        // Errors arrive as exceptions with the library's message.
        try {
            shapemend::extract(*job, 42);
            std::fprintf(stderr, "FAIL: an unknown part was accepted\n");
            return 1;
        } catch (const shapemend::error &e) {
            if (e.status() != SHAPEMEND_ERR_INVALID_ARGUMENT) throw;
            std::printf("expected error: %s\n", e.what());
        }
    } catch (const shapemend::error &e) {
        std::fprintf(stderr, "error: %s\n", e.what());
        return 1;
    }
    return 0;
}
