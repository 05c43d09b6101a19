//! The link's frame tap: a hook that sees every raw frame a [`Link`](crate::link::Link)
//! sends and every CRC-valid frame it receives, attached once after the link opened.
//!
//! The link only calls [`FrameTap::frame`]; what is done with the bytes belongs to the layer
//! that attaches the tap (the flight log's `.tlog` writer implements it), so the link never
//! imports its recorders.

use std::sync::{Arc, OnceLock};

/// Something that sees the raw frames of a link, in the order they were sent or received.
///
/// Called on the link's send and receive paths, so an implementation must never block: queue
/// the bytes and return (drop and count what does not fit).
pub trait FrameTap: Send + Sync + std::fmt::Debug {
    /// One raw MAVLink frame (v1 or v2, with its signature if signed), just sent or received.
    fn frame(&self, bytes: &[u8]);
}

/// The slot a link's pipelines share: empty until a tap is attached, set at most once.
pub(crate) type TapSlot = Arc<OnceLock<Arc<dyn FrameTap>>>;

/// Passes `bytes` to the tap in `slot`, if one is attached.
pub(crate) fn record(slot: &TapSlot, bytes: &[u8]) {
    if let Some(tap) = slot.get() {
        tap.frame(bytes);
    }
}

#[cfg(test)]
mod tests {
    use std::sync::Mutex;

    use super::*;

    #[derive(Debug, Default)]
    struct Collect(Mutex<Vec<Vec<u8>>>);

    impl FrameTap for Collect {
        fn frame(&self, bytes: &[u8]) {
            self.0.lock().expect("not poisoned").push(bytes.to_vec());
        }
    }

    #[test]
    fn frames_reach_the_tap_only_once_attached_and_the_first_tap_stays() {
        let slot: TapSlot = Arc::default();
        record(&slot, b"before");
        let first = Arc::new(Collect::default());
        assert!(slot.set(first.clone()).is_ok());
        assert!(slot.set(Arc::new(Collect::default())).is_err());
        record(&slot, b"after");
        assert_eq!(*first.0.lock().expect("not poisoned"), [b"after".to_vec()]);
    }
}
