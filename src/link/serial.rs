//! Serial links. The serial port itself is the mavlink crate's (tokio-serial is not a direct
//! dependency of fxtrack), read as raw CRC-valid frames that then go through fxtrack's own
//! pipeline (signing policy, sequence accounting, decoding). Because the crate does the
//! framing, `bytes_skipped` and the rejection counters stay 0 on serial links, and
//! `datagrams` counts frames.
//!
//! Writes go through a small queue to a writer task: a full queue drops the frame (counted
//! as `dropped_would_block`) so a slow serial line never stalls the control loop.

use std::collections::VecDeque;
use std::sync::{Arc, Mutex, PoisonError};

use mavlink::error::MessageReadError;
use mavlink::{
    AsyncConnectable, AsyncConnection, AsyncMavConnection, MAVLinkMessageRaw, MAVLinkV2MessageRaw,
    SerialConfig,
};
use tokio::sync::mpsc;

use crate::link::codec::{EncodedFrame, WireMessage};
use crate::link::inbound::InboundDecoder;
use crate::link::io::{Incoming, LinkError, SendOutcome};
use crate::link::signing;
use crate::link::stats::LinkStats;

/// Frames waiting for the serial writer: at 57600 baud about 150 ms of setpoints; more
/// would only deliver stale ones.
const WRITE_QUEUE: usize = 8;

pub(crate) struct Serial {
    conn: Arc<AsyncConnection<WireMessage>>,
    rx: tokio::sync::Mutex<SerialRx>,
    tx: mpsc::Sender<MAVLinkV2MessageRaw>,
    writer_error: Arc<Mutex<Option<String>>>,
}

struct SerialRx {
    queue: VecDeque<Incoming>,
    decoder: InboundDecoder,
}

impl Serial {
    pub(crate) async fn open(
        path: &str,
        baud: u32,
        decoder: InboundDecoder,
    ) -> Result<Self, LinkError> {
        let config = SerialConfig::new(path.to_owned(), baud);
        let mut conn = config
            .connect_async::<WireMessage>()
            .await
            .map_err(|source| LinkError::Open {
                endpoint: format!("serial:{path}:{baud}"),
                source,
            })?;
        conn.set_allow_recv_any_version(true);
        let conn = Arc::new(conn);
        let (tx, mut queue) = mpsc::channel::<MAVLinkV2MessageRaw>(WRITE_QUEUE);
        let writer_error = Arc::new(Mutex::new(None));
        let writer = Arc::clone(&conn);
        let error_slot = Arc::clone(&writer_error);
        tokio::spawn(async move {
            while let Some(raw) = queue.recv().await {
                if let Err(e) = writer.send_raw(&MAVLinkMessageRaw::V2(raw)).await {
                    tracing::warn!(error = %e, "serial write failed; the writer stops");
                    *error_slot.lock().unwrap_or_else(PoisonError::into_inner) =
                        Some(e.to_string());
                    break;
                }
            }
        });
        Ok(Self {
            conn,
            rx: tokio::sync::Mutex::new(SerialRx {
                queue: VecDeque::new(),
                decoder,
            }),
            tx,
            writer_error,
        })
    }

    /// Cancel-safe: the crate's reader keeps partial frames buffered across cancellations,
    /// and decoded frames wait in the queue.
    pub(crate) async fn recv(&self, stats: &Mutex<LinkStats>) -> Result<Incoming, LinkError> {
        let mut rx = self.rx.lock().await;
        loop {
            if let Some(incoming) = rx.queue.pop_front() {
                return Ok(incoming);
            }
            let raw = match self.conn.recv_raw().await {
                Ok(raw) => raw,
                Err(MessageReadError::Io(e)) => return Err(LinkError::Io(e)),
                // Raw reads do not parse payloads; nothing else can come back.
                Err(MessageReadError::Parse(_)) => continue,
            };
            let bytes = match &raw {
                MAVLinkMessageRaw::V1(m) => m.raw_bytes(),
                MAVLinkMessageRaw::V2(m) => m.raw_bytes(),
            };
            let SerialRx { queue, decoder } = &mut *rx;
            let mut stats = stats.lock().unwrap_or_else(PoisonError::into_inner);
            decoder.datagram(bytes, signing::timestamp_now(), &mut stats, |received| {
                queue.push_back(Incoming {
                    received,
                    source: None,
                    from_locked_peer: true,
                });
            });
        }
    }

    pub(crate) fn try_write(&self, frame: &EncodedFrame) -> Result<SendOutcome, LinkError> {
        if let Some(e) = self
            .writer_error
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .clone()
        {
            return Err(LinkError::SerialWriter(e));
        }
        let bytes = frame.as_bytes().len();
        match self.tx.try_send(*frame.raw()) {
            Ok(()) => Ok(SendOutcome::Sent { bytes }),
            Err(mpsc::error::TrySendError::Full(_)) => Ok(SendOutcome::Dropped),
            Err(mpsc::error::TrySendError::Closed(_)) => {
                Err(LinkError::SerialWriter("serial writer task ended".into()))
            }
        }
    }
}
