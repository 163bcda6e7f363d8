use std::process::ExitCode;

fn main() -> ExitCode {
    // Mesa's software Vulkan driver prints "XDG_RUNTIME_DIR is invalid" when it is unset; any
    // writable folder silences it. Set before any thread exists.
    if std::env::var_os("XDG_RUNTIME_DIR").is_none() {
        std::env::set_var("XDG_RUNTIME_DIR", std::env::temp_dir());
    }
    match psicert::cli::main() {
        Ok(code) => code,
        Err(e) => {
            // A closed pipe (`psicert … | head`) is not an error worth a message.
            if e.chain().any(|c| {
                c.downcast_ref::<std::io::Error>().is_some_and(|io| io.kind() == std::io::ErrorKind::BrokenPipe)
            }) {
                return ExitCode::SUCCESS;
            }
            eprintln!("psicert: error: {e:#}");
            ExitCode::from(2)
        }
    }
}
