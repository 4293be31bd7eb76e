//! The `patchdict` binary: the command line (`cli/`), a thin layer that parses arguments,
//! calls the library and prints.

mod cli;

fn main() -> std::process::ExitCode {
    cli::main()
}
