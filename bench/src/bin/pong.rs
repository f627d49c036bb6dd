//! `bench-pong`: the echoing side of the bench's iceoryx2 ping-pong
//! (started by `quad-ilc bench`, see `quad_ilc_bench::pingpong`).

fn main() -> std::process::ExitCode {
    quad_ilc_bench::helper_main(quad_ilc_bench::pingpong::pong)
}
