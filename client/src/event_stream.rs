//! Server-sent events as the client reads them: the bytes of a stream cut into events at
//! blank lines (`\n\n` or `\r\n\r\n`), and each event's `event:` and `data:` fields.
//!
//! The bytes come from the network, so the cut is bounded: each byte is scanned once, however
//! the stream is split into frames, and an event longer than [`MAX_EVENT`] is an error rather
//! than a buffer that grows without end.

use bytes::{Buf, BytesMut};
use http_body_util::BodyExt;

use crate::error::ClientError;

/// Longest event read, bytes: a session's events are a few KiB.
pub const MAX_EVENT: usize = 16 << 20;

/// One server-sent event: its name and its data.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ServerEvent {
    /// `event:`, `message` when the event names none.
    pub name: String,
    /// `data:`, its lines joined.
    pub data: String,
}

/// A stream of server-sent events (`GET /v1/sessions/{id}/events`, `GET /v1/events`).
pub struct EventStream {
    body: hyper::body::Incoming,
    events: EventBuffer,
}

impl EventStream {
    pub(crate) fn new(body: hyper::body::Incoming) -> Self {
        Self {
            body,
            events: EventBuffer::default(),
        }
    }

    /// The next event; `None` when the stream has ended.
    pub async fn next(&mut self) -> Result<Option<ServerEvent>, ClientError> {
        loop {
            if let Some(event) = self.events.next_event()? {
                return Ok(Some(event));
            }
            match self.body.frame().await {
                None => return Ok(None),
                Some(Err(e)) => return Err(ClientError::Unreachable(e.to_string())),
                Some(Ok(frame)) => {
                    if let Ok(data) = frame.into_data() {
                        self.events.push(&data);
                    }
                }
            }
        }
    }
}

/// The bytes read and not yet cut into events.
#[derive(Default)]
struct EventBuffer {
    buf: BytesMut,
    /// Bytes at the front of `buf` known to hold no end of an event.
    scanned: usize,
}

impl EventBuffer {
    fn push(&mut self, data: &[u8]) {
        self.buf.extend_from_slice(data);
    }

    /// The next whole event in the buffer, skipping comments (keep-alives); `Ok(None)` when
    /// more bytes are needed, an error when an event is longer than [`MAX_EVENT`].
    fn next_event(&mut self) -> Result<Option<ServerEvent>, ClientError> {
        while let Some(end) = self.end_of_event() {
            let block = self.buf.split_to(end);
            self.scanned = 0;
            if let Some(event) = parse_event(&String::from_utf8_lossy(&block)) {
                return Ok(Some(event));
            }
        }
        if self.buf.len() > MAX_EVENT {
            self.buf.advance(self.buf.len());
            self.scanned = 0;
            return Err(ClientError::Protocol("an event larger than 16 MiB".into()));
        }
        Ok(None)
    }

    /// Where the first blank line in the buffer ends, if it has one. A search resumes two
    /// bytes before where the last one stopped, as a blank line may straddle two frames.
    fn end_of_event(&mut self) -> Option<usize> {
        let buf = &self.buf[..];
        for (i, _) in buf
            .iter()
            .enumerate()
            .skip(self.scanned.saturating_sub(2))
            .filter(|(_, b)| **b == b'\n')
        {
            match buf.get(i + 1) {
                Some(b'\n') => return Some(i + 2),
                Some(b'\r') if buf.get(i + 2) == Some(&b'\n') => return Some(i + 3),
                _ => {}
            }
        }
        self.scanned = buf.len();
        None
    }
}

/// One block of `field: value` lines; comments (keep-alives) give nothing.
fn parse_event(block: &str) -> Option<ServerEvent> {
    let (mut name, mut data) = (String::from("message"), Vec::new());
    for line in block.lines() {
        let (field, value) = line.split_once(':').unwrap_or((line, ""));
        let value = value.strip_prefix(' ').unwrap_or(value);
        match field {
            "event" => name = value.to_string(),
            "data" => data.push(value),
            _ => {}
        }
    }
    (!data.is_empty()).then(|| ServerEvent {
        name,
        data: data.join("\n"),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// Every event in `bytes`, fed in pieces cut at `cuts`, and whether the stream was refused.
    fn read_in_pieces(bytes: &[u8], cuts: &[usize]) -> (Vec<ServerEvent>, bool) {
        let mut cuts: Vec<usize> = cuts.iter().map(|c| c % (bytes.len() + 1)).collect();
        cuts.push(bytes.len());
        cuts.sort_unstable();
        let (mut buffer, mut events, mut start) = (EventBuffer::default(), Vec::new(), 0);
        for cut in cuts {
            buffer.push(&bytes[start..cut]);
            start = cut;
            loop {
                match buffer.next_event() {
                    Ok(Some(event)) => events.push(event),
                    Ok(None) => break,
                    Err(_) => return (events, true),
                }
            }
        }
        (events, false)
    }

    #[test]
    fn events_read_as_the_service_writes_them() {
        let e = parse_event("event: step\ndata: {\"a\":1}\n\n").unwrap();
        assert_eq!((e.name.as_str(), e.data.as_str()), ("step", "{\"a\":1}"));
        let e = parse_event("data:x\ndata: y\n").unwrap();
        assert_eq!((e.name.as_str(), e.data.as_str()), ("message", "x\ny"));
        assert_eq!(parse_event(": keep-alive\n\n"), None);
    }

    #[test]
    fn a_stream_is_cut_at_blank_lines_of_either_ending() {
        let stream =
            b": keep-alive\n\nevent: step\ndata: 1\n\nevent: a\r\ndata: 2\r\n\r\ndata: 3\n";
        let (events, refused) = read_in_pieces(stream, &[]);
        let got: Vec<_> = events
            .iter()
            .map(|e| (e.name.as_str(), e.data.as_str()))
            .collect();
        assert_eq!(got, [("step", "1"), ("a", "2")]);
        assert!(!refused, "an unfinished event waits for more bytes");
        // The blank line split across frames, byte by byte.
        let every: Vec<usize> = (0..stream.len()).collect();
        assert_eq!(read_in_pieces(stream, &every).0, events);
    }

    #[test]
    fn an_event_longer_than_the_limit_is_refused_and_its_bytes_let_go() {
        let mut buffer = EventBuffer::default();
        buffer.push(b"data: ");
        buffer.push(&vec![b'x'; MAX_EVENT]);
        assert!(buffer.next_event().is_err());
        assert_eq!(buffer.buf.len(), 0);
        // An event exactly at the limit is read.
        let mut buffer = EventBuffer::default();
        let mut event = b"data: ".to_vec();
        event.resize(MAX_EVENT - 2, b'y');
        event.extend_from_slice(b"\n\n");
        buffer.push(&event);
        let read = buffer.next_event().unwrap().unwrap();
        assert_eq!(read.data.len(), MAX_EVENT - 2 - 6);
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(2000))]

        /// Arbitrary bytes, and bytes made of the stream's own pieces, read the same whole and
        /// in any frames, without a panic.
        #[test]
        fn any_bytes_read_the_same_in_any_frames(
            bytes in prop_oneof![
                proptest::collection::vec(any::<u8>(), 0..512),
                proptest::collection::vec(
                    prop_oneof![
                        Just(b"\n".to_vec()), Just(b"\r\n".to_vec()), Just(b"\r".to_vec()),
                        Just(b"data: ".to_vec()), Just(b"event:".to_vec()), Just(b": c".to_vec()),
                        Just(vec![0xff, 0xfe]), Just("é".as_bytes().to_vec()),
                        proptest::collection::vec(any::<u8>(), 0..4),
                    ],
                    0..64,
                ).prop_map(|parts| parts.concat()),
            ],
            cuts in proptest::collection::vec(any::<usize>(), 0..16),
        ) {
            let whole = read_in_pieces(&bytes, &[]);
            prop_assert_eq!(read_in_pieces(&bytes, &cuts), whole.clone());
            // Every event read was ended by a blank line: as many as the stream has.
            let blank_lines = bytes.windows(2).filter(|w| w == b"\n\n").count()
                + bytes.windows(3).filter(|w| w == b"\n\r\n").count();
            prop_assert!(whole.0.len() <= blank_lines);
        }
    }
}
