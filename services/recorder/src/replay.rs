//! Reads a recording back: the samples of `recording.mcap`, in file order.

use crate::json::{
    CommandJson, CorrectionJson, EstimateJson, MocapJson, SetpointJson, StatusJson,
    VehicleStateJson,
};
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
        let data: &[u8] = &message.data;
        let r = match stream {
            Stream::VehicleState => {
                Recorded::State((&serde_json::from_slice::<VehicleStateJson>(data)?).into())
            }
            Stream::Mocap => Recorded::Mocap((&serde_json::from_slice::<MocapJson>(data)?).into()),
            Stream::Estimate => {
                Recorded::Estimate((&serde_json::from_slice::<EstimateJson>(data)?).into())
            }
            Stream::Command => {
                Recorded::Command((&serde_json::from_slice::<CommandJson>(data)?).into())
            }
            Stream::Setpoint => {
                Recorded::Setpoint((&serde_json::from_slice::<SetpointJson>(data)?).into())
            }
            Stream::Status => {
                Recorded::Status((&serde_json::from_slice::<StatusJson>(data)?).into())
            }
            Stream::Correction => {
                Recorded::Correction((&serde_json::from_slice::<CorrectionJson>(data)?).into())
            }
        };
        sink(r);
        n += 1;
    }
    Ok(n)
}
