// A C entry point over spvtools::Optimizer for src/lib.rs. No C++ exception crosses
// into Rust: every failure becomes a return code and a message.
#include <spirv-tools/optimizer.hpp>

#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <string>
#include <vector>

namespace {
char* copy_message(const std::string& text) {
    char* out = static_cast<char*>(std::malloc(text.size() + 1));
    if (out) std::memcpy(out, text.c_str(), text.size() + 1);
    return out;
}
}  // namespace

// Runs the passes named by `flags` (spirv-opt's command-line flags) on the module.
// Returns 0 and the optimised module in *out (malloc'ed, *out_words words), or non-zero
// and a message in *message (malloc'ed). The caller frees both with mvr_spirv_free.
extern "C" int mvr_spirv_optimize(const uint32_t* words, size_t word_count, const char* const* flags,
                                  size_t flag_count, uint32_t** out, size_t* out_words, char** message) {
    *out = nullptr;
    *out_words = 0;
    *message = nullptr;
    std::string log;
    try {
        spvtools::Optimizer optimizer(SPV_ENV_VULKAN_1_2);
        optimizer.SetMessageConsumer([&log](spv_message_level_t, const char*, const spv_position_t& at, const char* text) {
            log += "word " + std::to_string(at.index) + ": " + text + "\n";
        });
        std::vector<std::string> names(flags, flags + flag_count);
        if (!optimizer.RegisterPassesFromFlags(names)) {
            *message = copy_message("SPIRV-Tools rejected a pass flag\n" + log);
            return 1;
        }
        std::vector<uint32_t> result;
        spvtools::OptimizerOptions options;
        options.set_run_validator(false);  // the module was validated when it was built
        if (!optimizer.Run(words, word_count, &result, options)) {
            *message = copy_message("the optimizer failed\n" + log);
            return 2;
        }
        *out = static_cast<uint32_t*>(std::malloc(result.size() * sizeof(uint32_t)));
        if (!*out) {
            *message = copy_message("out of memory");
            return 3;
        }
        std::memcpy(*out, result.data(), result.size() * sizeof(uint32_t));
        *out_words = result.size();
        return 0;
    } catch (const std::exception& e) {
        *message = copy_message(std::string("SPIRV-Tools threw: ") + e.what());
    } catch (...) {
        *message = copy_message("SPIRV-Tools threw an unknown exception");
    }
    return 4;
}

extern "C" void mvr_spirv_free(void* p) { std::free(p); }
