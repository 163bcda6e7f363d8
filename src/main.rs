use std::process::ExitCode;

fn main() -> ExitCode {
    // Mesa's software Vulkan driver prints "XDG_RUNTIME_DIR is invalid" when it is unset; any
    // writable folder silences it. Set before any thread exists.
    if std::env::var_os("XDG_RUNTIME_DIR").is_none() {
        std::env::set_var("XDG_RUNTIME_DIR", std::env::temp_dir());
    }
    psicert::cli::main()
}
