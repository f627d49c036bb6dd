//! Per-sample latency records of one service, read by `quad-ilc bench`.
//!
//! With `--latency-log FILE` a service keeps, for every input sample it
//! handles, the sample's tick and timestamps, the time it received it and the
//! time it published its output. The records go into a preallocated `Vec` (no
//! I/O and no allocation in the loop) and are written as CSV when the log is
//! dropped, i.e. on every way out of the service's `run`.
//!
//! File format, one line per record after a header line, all times
//! `CLOCK_MONOTONIC` ns (see [`quad_ilc_transport::mono_ns`]), 0 = unknown:
//!
//! ```text
//! tick,origin_mono_ns,input_publish_mono_ns,receive_mono_ns,output_publish_mono_ns
//! ```

use quad_ilc_core::msg::Header;
use std::io::Write;
use std::path::{Path, PathBuf};

/// Header line of a latency log file.
pub const CSV_HEADER: &str =
    "tick,origin_mono_ns,input_publish_mono_ns,receive_mono_ns,output_publish_mono_ns";

/// One handled input sample.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LatencyRecord {
    /// Control tick of the input sample.
    pub tick: u64,
    /// The input's `origin_mono_ns`: when the originating mocap sample was published.
    pub origin_ns: u64,
    /// The input's `publish_mono_ns`: when the upstream process published it.
    pub input_publish_ns: u64,
    /// When this process took the input out of its subscriber.
    pub receive_ns: u64,
    /// When this process published its output for it; 0 if it publishes none.
    pub output_publish_ns: u64,
}

impl LatencyRecord {
    /// A row of [`LatencyLog::record_missed`]: a tick that never ran.
    pub fn is_missed_tick(&self) -> bool {
        self.origin_ns == 0
            && self.input_publish_ns == 0
            && self.receive_ns == 0
            && self.output_publish_ns == 0
    }
}

/// The latency records of one process; inert without a path.
#[derive(Debug)]
pub struct LatencyLog {
    path: Option<PathBuf>,
    records: Vec<LatencyRecord>,
    overflowed: u64,
}

impl LatencyLog {
    /// Records kept at most (about 17 minutes at 1 kHz); later ones are counted, not kept.
    pub const CAPACITY: usize = 1 << 20;

    /// A log written to `path` when dropped; `None`: records nothing.
    pub fn new(path: Option<PathBuf>) -> Self {
        let capacity = if path.is_some() { Self::CAPACITY } else { 0 };
        Self {
            path,
            records: Vec::with_capacity(capacity),
            overflowed: 0,
        }
    }

    /// True if records are kept.
    pub fn enabled(&self) -> bool {
        self.path.is_some()
    }

    /// Records the handling of the sample with header `input`, received at
    /// `receive_ns`, whose output was published at `output_publish_ns`.
    #[inline]
    pub fn record(&mut self, input: &Header, receive_ns: u64, output_publish_ns: u64) {
        if self.path.is_none() {
            return;
        }
        if self.records.len() == self.records.capacity() {
            self.overflowed += 1;
            return;
        }
        self.records.push(LatencyRecord {
            tick: input.tick,
            origin_ns: input.origin_mono_ns,
            input_publish_ns: input.publish_mono_ns,
            receive_ns,
            output_publish_ns,
        });
    }

    /// The records kept so far.
    pub fn records(&self) -> &[LatencyRecord] {
        &self.records
    }

    /// Records that the vehicle never ran tick `tick` (its pacer missed it):
    /// a row of that tick with every time 0, which
    /// [`LatencyRecord::is_missed_tick`] recognises.
    pub fn record_missed(&mut self, tick: u64) {
        self.record(&Header::new(0, tick, 0.0, 0.0), 0, 0);
    }

    /// Writes the file now (through a temporary file, so a reader never sees
    /// half of it); dropping the log afterwards writes nothing more.
    pub fn save(&mut self) -> std::io::Result<()> {
        let Some(path) = self.path.take() else {
            return Ok(());
        };
        if self.overflowed > 0 {
            tracing::warn!(
                dropped = self.overflowed,
                "latency log full: later records were not kept"
            );
        }
        write_csv(&path, &self.records)
    }

    /// Reads a file written by [`LatencyLog::save`].
    pub fn read(path: &Path) -> anyhow::Result<Vec<LatencyRecord>> {
        use anyhow::Context;
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read latency log {}", path.display()))?;
        let mut lines = text.lines();
        if lines.next() != Some(CSV_HEADER) {
            anyhow::bail!("{} is not a latency log (bad header)", path.display());
        }
        let mut out = Vec::new();
        for (n, line) in lines.enumerate() {
            let mut fields = line.split(',').map(str::parse::<u64>);
            let mut next = || -> anyhow::Result<u64> {
                fields
                    .next()
                    .ok_or_else(|| anyhow::anyhow!("missing field"))?
                    .map_err(anyhow::Error::from)
            };
            let record = (|| -> anyhow::Result<LatencyRecord> {
                Ok(LatencyRecord {
                    tick: next()?,
                    origin_ns: next()?,
                    input_publish_ns: next()?,
                    receive_ns: next()?,
                    output_publish_ns: next()?,
                })
            })()
            .with_context(|| format!("{} line {}", path.display(), n + 2))?;
            out.push(record);
        }
        Ok(out)
    }
}

impl Drop for LatencyLog {
    fn drop(&mut self) {
        if let Err(e) = self.save() {
            tracing::warn!(error = %e, "cannot write the latency log");
        }
    }
}

fn write_csv(path: &Path, records: &[LatencyRecord]) -> std::io::Result<()> {
    let tmp = path.with_extension("tmp");
    {
        let mut w = std::io::BufWriter::new(std::fs::File::create(&tmp)?);
        writeln!(w, "{CSV_HEADER}")?;
        for r in records {
            writeln!(
                w,
                "{},{},{},{},{}",
                r.tick, r.origin_ns, r.input_publish_ns, r.receive_ns, r.output_publish_ns
            )?;
        }
        w.flush()?;
    }
    std::fs::rename(&tmp, path)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn records_round_trip_through_the_file() {
        let path = std::env::temp_dir().join(format!("latency-log-{}.csv", std::process::id()));
        let mut header = Header::new(3, 7, 0.0, 0.0);
        header.origin_mono_ns = 100;
        header.publish_mono_ns = 150;
        {
            let mut log = LatencyLog::new(Some(path.clone()));
            log.record(&header, 170, 180);
            header.tick = 8;
            log.record(&header, 175, 0);
        }
        let back = LatencyLog::read(&path).unwrap();
        assert_eq!(
            back,
            vec![
                LatencyRecord {
                    tick: 7,
                    origin_ns: 100,
                    input_publish_ns: 150,
                    receive_ns: 170,
                    output_publish_ns: 180
                },
                LatencyRecord {
                    tick: 8,
                    origin_ns: 100,
                    input_publish_ns: 150,
                    receive_ns: 175,
                    output_publish_ns: 0
                },
            ]
        );
        std::fs::remove_file(path).unwrap();
    }

    #[test]
    fn without_a_path_nothing_is_kept() {
        let mut log = LatencyLog::new(None);
        log.record(&Header::default(), 1, 2);
        assert!(!log.enabled());
        assert!(log.records().is_empty());
    }
}
