//! The `patchdict` binary: everything lives in the library's `cli` module.

fn main() -> std::process::ExitCode {
    patchdict::cli::main()
}
