//! The `rescue-station` binary: everything lives in the library.

fn main() -> std::process::ExitCode {
    rescue_station::cli::main()
}
