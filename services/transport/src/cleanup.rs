//! Removal of the shared memory left behind by processes that died without
//! running `Drop` (kill -9, crash, power-off of a test runner).
//!
//! iceoryx2 tracks every node with a monitoring token (a file lock held by the
//! owning process). When the process dies the lock is released, the node is
//! reported as `NodeState::Dead`, and its ports, connections and services can
//! be removed by anyone with `DeadNodeView::blocking_remove_stale_resources`.

use crate::error::{Result, TransportError};
use iceoryx2::config::Config;
use iceoryx2::node::{NodeCleanupFailure, NodeDetails, NodeView};
use iceoryx2::prelude::*;
use std::time::Duration;

/// How long to wait for another process that is cleaning up the same dead node.
const CLEANUP_WAIT: Duration = Duration::from_secs(1);

/// What [`cleanup_stale`] found.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CleanupReport {
    /// Dead nodes whose resources were removed.
    pub removed: usize,
    /// Dead nodes whose resources could not be removed (see the log).
    pub failed: usize,
    /// Nodes of this prefix that are still alive (another launch with the same
    /// prefix, or processes that have not exited yet).
    pub alive: usize,
}

/// Removes the stale resources of every dead node of the launch `prefix`
/// (nodes named `"{prefix}/…"` by [`Transport::new`](crate::Transport::new));
/// an empty prefix means every dead node on the machine.
///
/// For the launcher, before and after a run. Processes do not need it: each
/// `Transport::new` already removes all dead nodes.
pub fn cleanup_stale(prefix: &str) -> Result<CleanupReport> {
    crate::transport::quiet_iceoryx_log();
    let node_prefix = format!("{prefix}/");
    let belongs = |details: &Option<NodeDetails>| match details {
        _ if prefix.is_empty() => true,
        Some(details) => details.name().as_str().starts_with(&node_prefix),
        None => false,
    };
    let mut report = CleanupReport::default();
    Node::<ipc::Service>::list(Config::global_config(), |state| {
        match state {
            NodeState::Alive(view) => {
                if belongs(view.details()) {
                    report.alive += 1;
                }
            }
            NodeState::Dead(view) => {
                if belongs(view.details()) {
                    let id = *view.id();
                    match view.blocking_remove_stale_resources(CLEANUP_WAIT) {
                        Ok(()) | Err(NodeCleanupFailure::ResourcesAlreadyCleanedUp) => {
                            report.removed += 1;
                        }
                        Err(e) => {
                            report.failed += 1;
                            tracing::warn!(node = ?id, error = ?e, "cannot remove stale resources");
                        }
                    }
                }
            }
            NodeState::Inaccessible(_) | NodeState::Undefined(_) => {}
        }
        CallbackProgression::Continue
    })
    .map_err(|e| TransportError::Cleanup {
        detail: format!("cannot list the iceoryx2 nodes: {e:?}"),
    })?;
    if report.removed > 0 || report.failed > 0 {
        tracing::info!(
            prefix,
            removed = report.removed,
            failed = report.failed,
            "removed stale resources of dead iceoryx2 nodes"
        );
    }
    Ok(report)
}

/// A live iceoryx2 node of a run: its process name and pid.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LiveNode {
    /// The part after `"{prefix}/"` (`controller`, `launcher`, …).
    pub name: String,
    /// The process that owns it (`None` if iceoryx2 cannot tell).
    pub pid: Option<i32>,
}

impl std::fmt::Display for LiveNode {
    /// `controller (pid 4242)`.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.pid {
            Some(pid) => write!(f, "{} (pid {pid})", self.name),
            None => write!(f, "{}", self.name),
        }
    }
}

/// The live nodes of `prefix`, sorted by name: the processes of a run that is
/// still going (dead ones are not listed; [`cleanup_stale`] removes them).
pub fn live_nodes(prefix: &str) -> Result<Vec<LiveNode>> {
    crate::transport::quiet_iceoryx_log();
    let node_prefix = format!("{prefix}/");
    let mut nodes = Vec::new();
    Node::<ipc::Service>::list(Config::global_config(), |state| {
        if let NodeState::Alive(view) = state {
            if let Some(details) = view.details() {
                if let Some(name) = details.name().as_str().strip_prefix(&node_prefix) {
                    nodes.push(LiveNode {
                        name: name.to_owned(),
                        pid: view.id().pid::<ipc::Service>().ok().map(|p| p.value()),
                    });
                }
            }
        }
        CallbackProgression::Continue
    })
    .map_err(|e| TransportError::Cleanup {
        detail: format!("cannot list the iceoryx2 nodes: {e:?}"),
    })?;
    nodes.sort_by(|a, b| a.name.cmp(&b.name).then(a.pid.cmp(&b.pid)));
    Ok(nodes)
}

/// Process names (the part after `"{prefix}/"`) of the live nodes of `prefix`.
///
/// The launcher uses it to tell when every process of a run is up.
pub fn alive_nodes(prefix: &str) -> Result<Vec<String>> {
    Ok(live_nodes(prefix)?.into_iter().map(|n| n.name).collect())
}
