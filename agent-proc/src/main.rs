fn main() {
    eprintln!("agent-proc: not built yet");
    std::process::exit(2);
}
