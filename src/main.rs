fn main() {
    eprintln!("dronedar-server: the serving path is not built yet (see issue 'Ranging server')");
    std::process::exit(2);
}
