//! The `iterfx` binary: forwards its arguments to the library's CLI.
fn main() -> std::process::ExitCode {
    iterfx::cli::main(std::env::args_os())
}
