//! The `iterfx-bench` binary: forwards its arguments to [`iterfx_bench::cli::main`].

fn main() -> std::process::ExitCode {
    iterfx_bench::cli::main(std::env::args_os())
}
