use std::process::ExitCode;

fn main() -> ExitCode {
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
