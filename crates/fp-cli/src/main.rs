//! The `fpgait` binary: see [`fp_cli`].
fn main() -> std::process::ExitCode {
    fp_cli::main_with_args(std::env::args_os())
}
