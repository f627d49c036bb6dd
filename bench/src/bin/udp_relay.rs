//! `bench-udp-relay`: one relay of the bench's UDP reference chain
//! (started by `quad-ilc bench`, see `quad_ilc_bench::udp`).

fn main() -> std::process::ExitCode {
    quad_ilc_bench::helper_main(quad_ilc_bench::udp::relay)
}
