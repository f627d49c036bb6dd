//! `observer`: the state-observer process; see the library for what it does.

use quad_ilc_kit::{service_args, service_main, NoArgs};
use std::process::ExitCode;

fn main() -> ExitCode {
    let args = service_args!(NoArgs);
    service_main("observer", &args.common, |kit| observer::run(&kit))
}
