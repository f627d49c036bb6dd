//! Starting and supervising the processes of a run.
//!
//! - [`supervisor`]: the one process supervisor (children in their own
//!   process groups, pids by name, stdout lines, exits named with their
//!   signal, SIGTERM → grace → SIGKILL teardown), used by `launch` and the bench;
//! - [`pipeline`]: the pipeline as a spec — roles → children, what each
//!   subscribes to, the staged start and the probe that waits for it;
//! - [`config`]: the run's configuration, resolved and written once to
//!   `OUT/config.toml` for every child;
//! - [`run`]: one `quad-ilc launch`, from the resolved config to the outputs;
//! - [`operator`]: operator requests (the launcher's keys, `quad-ilc ctl`).
#![warn(missing_docs)]

pub mod config;
pub mod operator;
pub mod pipeline;
pub mod run;
pub mod supervisor;

pub use run::{launch, Launch, Outcome};
pub use supervisor::{find_binary, ChildExit, ChildSpec, Line, Supervisor};
