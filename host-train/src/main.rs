fn main() -> std::process::ExitCode {
    crossway_train::cli::main()
}
