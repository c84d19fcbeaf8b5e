//! The compact encodings: fixed little-endian binary forms of a [`Measurement`] and a
//! [`StepResult`], for robots that exchange many messages a second with the service over
//! zenoh. They carry the same values as the JSON, every `f64` bit for bit, and are told
//! apart from JSON by the sample's zenoh encoding ([`MEASUREMENT_ENCODING`],
//! [`RESULT_ENCODING`]).
//!
//! Why: at fleet scale JSON is most of the wire's cost. Decoding a 12-point measurement
//! from its decimal digits takes about 2 us, encoding its result 1.5 us in the service and
//! decoding it 1.5 to 2.7 us in the robot; the compact forms take tens of nanoseconds
//! (`cargo bench -p servo-proto --bench wire`).
//!
//! A robot asks for compact results with a flag in its compact measurement ([`Reply`]); a
//! JSON measurement, and a payload the service cannot read, are answered in JSON. The
//! layouts are in [`measurement`] and [`result`], and in docs/protocol.md.
//!
//! [`Measurement`]: crate::Measurement
//! [`StepResult`]: crate::StepResult

pub mod measurement;
pub mod result;

pub use measurement::seq_of;

/// The zenoh encoding of a compact measurement (`application/octet-stream` with this schema).
pub const MEASUREMENT_ENCODING: &str = "application/octet-stream;servo.measurement.v1";

/// The zenoh encoding of a compact step result.
pub const RESULT_ENCODING: &str = "application/octet-stream;servo.result.v1";

/// How a robot wants the results of its compact measurements: a flag in the measurement.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Reply {
    /// Results as JSON, like every other door's.
    #[default]
    Json,
    /// Results in the compact form ([`RESULT_ENCODING`]).
    Compact,
}

/// Why bytes are not a compact message, or why a message has no compact form.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CompactError {
    /// Fewer bytes than a measurement's header (the byte count).
    #[error("a compact measurement has a 12-byte header; got {0} bytes")]
    TooShort(usize),
    /// Flag bits this version does not know.
    #[error("unknown flags {0:#04x} in a compact message")]
    Flags(u8),
    /// A measurement whose length is not what its header says.
    #[error("a compact measurement of {points} points is {expected} bytes; got {got}")]
    Length {
        /// The point count in the header.
        points: usize,
        /// The length that count and the flags make.
        expected: usize,
        /// The length received.
        got: usize,
    },
    /// A message with what the compact form does not carry: a result's detections (a result
    /// of a camera frame goes out in JSON), a measurement's depth priors.
    #[error("a message with {0} has no compact form")]
    NoCompactForm(&'static str),
    /// A result that ends before its fields do.
    #[error("a compact result ends after {got} bytes; its fields need at least {needed}")]
    Truncated {
        /// How many bytes its header says it needs, at least.
        needed: usize,
        /// How many it has.
        got: usize,
    },
    /// Bytes after a result's last field (their count).
    #[error("a compact result has {0} bytes past its last field")]
    Trailing(usize),
    /// A status or estimator code this version does not know.
    #[error("unknown {field} {value} in a compact result")]
    Unknown {
        /// Which field.
        field: &'static str,
        /// Its code.
        value: u8,
    },
    /// A text field (named) that is not UTF-8.
    #[error("the {0} in a compact result is not UTF-8")]
    Utf8(&'static str),
    /// More of something than the layout's counts can hold.
    #[error("at most {max} {what} fit a compact message; got {got}")]
    TooMany {
        /// What there is too much of.
        what: &'static str,
        /// The most the layout holds.
        max: usize,
        /// How many there were.
        got: usize,
    },
    /// A measurement whose depths do not match its points.
    #[error("a compact measurement has one depth per point; got {depths} for {points} points")]
    DepthCount {
        /// Its points.
        points: usize,
        /// Its depths.
        depths: usize,
    },
}

/// A count as the `u8`, `u16` or `u32` a layout stores it in.
fn count<T: TryFrom<usize>>(what: &'static str, n: usize) -> Result<T, CompactError> {
    T::try_from(n).map_err(|_| CompactError::TooMany {
        what,
        max: match std::mem::size_of::<T>() {
            1 => u8::MAX as usize,
            2 => u16::MAX as usize,
            _ => u32::MAX as usize,
        },
        got: n,
    })
}

/// Reads fields one after another, refusing to read past the end.
struct Reader<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl<'a> Reader<'a> {
    fn new(bytes: &'a [u8]) -> Self {
        Self { bytes, at: 0 }
    }

    /// Fails unless `n` more bytes are there.
    fn ensure(&self, n: usize) -> Result<(), CompactError> {
        let end = self.at.saturating_add(n);
        if end > self.bytes.len() {
            return Err(CompactError::Truncated {
                needed: end,
                got: self.bytes.len(),
            });
        }
        Ok(())
    }

    fn take(&mut self, n: usize) -> Result<&'a [u8], CompactError> {
        let end = self.at.saturating_add(n);
        let taken = self
            .bytes
            .get(self.at..end)
            .ok_or(CompactError::Truncated {
                needed: end,
                got: self.bytes.len(),
            })?;
        self.at = end;
        Ok(taken)
    }

    fn array<const N: usize>(&mut self) -> Result<[u8; N], CompactError> {
        let mut out = [0; N];
        out.copy_from_slice(self.take(N)?);
        Ok(out)
    }

    fn u8(&mut self) -> Result<u8, CompactError> {
        Ok(self.array::<1>()?[0])
    }

    fn u16(&mut self) -> Result<u16, CompactError> {
        self.array().map(u16::from_le_bytes)
    }

    fn u32(&mut self) -> Result<u32, CompactError> {
        self.array().map(u32::from_le_bytes)
    }

    fn u64(&mut self) -> Result<u64, CompactError> {
        self.array().map(u64::from_le_bytes)
    }

    fn f64(&mut self) -> Result<f64, CompactError> {
        self.array().map(f64::from_le_bytes)
    }

    fn str(&mut self, n: usize, what: &'static str) -> Result<&'a str, CompactError> {
        std::str::from_utf8(self.take(n)?).map_err(|_| CompactError::Utf8(what))
    }

    /// Fails unless every byte has been read.
    fn finish(self) -> Result<(), CompactError> {
        match self.bytes.len() - self.at {
            0 => Ok(()),
            extra => Err(CompactError::Trailing(extra)),
        }
    }
}
