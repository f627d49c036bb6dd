//! `controller`: the feedback-loop process; see the library for what it does.

use quad_ilc_kit::{service_args, service_main, CorrectionsArgs};
use std::process::ExitCode;

fn main() -> ExitCode {
    let args = service_args!(CorrectionsArgs);
    service_main("controller", &args.common, |kit| {
        controller::run(&kit, args.own.corrections.as_deref())
    })
}
