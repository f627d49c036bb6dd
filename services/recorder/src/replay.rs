//! Reads a recording back: the samples of `recording.mcap`, in file order.

use crate::{RecordError, Recorded, Stream};
use std::path::Path;

/// Calls `sink` with every sample of the `streams` wanted, in the order they
/// were recorded (the canonical order). Returns how many were read.
pub fn replay(
    path: &Path,
    streams: &[Stream],
    mut sink: impl FnMut(Recorded),
) -> Result<u64, RecordError> {
    let bytes = std::fs::read(path).map_err(|e| RecordError::io(path, e))?;
    let mut n = 0;
    for message in mcap::MessageStream::new(&bytes)? {
        let message = message?;
        let Some(stream) = Stream::ALL
            .into_iter()
            .find(|s| s.topic() == message.channel.topic)
        else {
            continue;
        };
        if !streams.contains(&stream) {
            continue;
        }
        let r = crate::proto::decode(stream, &message.data)?;
        sink(r);
        n += 1;
    }
    Ok(n)
}
