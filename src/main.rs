//! The `dressflow` command line: graph tools, launcher, recording, and the MRD tools.
fn main() -> std::process::ExitCode {
    dressflow::cli::main()
}
