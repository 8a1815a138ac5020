//! The Braid triggerbox serial protocol (firmware version 14), both sides.
//!
//! The host sends two-byte ASCII commands, some with a binary payload
//! ([`Command`]); the device answers with framed packets
//! `[type][len][payload][checksum]` ([`Reply`]), where the checksum is the sum
//! of the payload bytes modulo 256 and `P` (clock) and `V` (version) replies
//! carry 7 bytes: `value: u8`, `pulsenumber: u32 LE`, `count: u16 LE`.
//!
//! Both decoders are incremental (feed them whatever the serial port gave),
//! bounded (they keep at most one packet's worth of bytes), never panic on
//! any input, and resynchronise: unknown bytes are skipped one at a time and
//! a packet whose checksum fails is discarded whole. Every skip is reported
//! as a [`DecodeIssue`] with its byte offset in the stream, so the link can
//! count and log it.
//!
//! Pulse counting convention (ours, and the simulated device's): `S0` sets
//! the counter to 0; each pulse increments it as it fires, so the first pulse
//! after `S1` is pulse 1, and a clock reply's `pulsenumber` is the number of
//! the last pulse fired.

/// The only firmware version the host accepts.
pub const FIRMWARE_VERSION: u8 = 14;
/// The device's timer clock, Hz (an AVR at 16 MHz).
pub const TIMER_CLOCK_HZ: f64 = 16_000_000.0;
/// Serial speed after the name handshake.
pub const BAUD: u32 = 115_200;
/// Payload length of `P` and `V` replies.
pub const REPLY_PAYLOAD: usize = 7;

/// Timer prescaler: the ASCII key of a `T=` command.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Prescaler {
    /// `'1'`: divide by 8.
    Div8,
    /// `'2'`: divide by 64.
    Div64,
}

impl Prescaler {
    pub fn key(self) -> u8 {
        match self {
            Prescaler::Div8 => b'1',
            Prescaler::Div64 => b'2',
        }
    }
    pub fn from_key(k: u8) -> Option<Self> {
        match k {
            b'1' => Some(Prescaler::Div8),
            b'2' => Some(Prescaler::Div64),
            _ => None,
        }
    }
    pub fn divisor(self) -> f64 {
        match self {
            Prescaler::Div8 => 8.0,
            Prescaler::Div64 => 64.0,
        }
    }
}

/// A pulse period: the timer's TOP value and prescaler.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Period {
    pub top: u16,
    pub prescaler: Prescaler,
}

impl Period {
    /// The device's default after a reset: 25 Hz (prescaler 64, top 10000).
    pub const RESET: Period = Period {
        top: 10_000,
        prescaler: Prescaler::Div64,
    };

    /// The period closest to `rate_hz`: of the two prescalers, the one whose
    /// rounded TOP gives the smaller rate error. `None` when no TOP in
    /// 1..=65535 reaches the rate.
    pub fn for_rate(rate_hz: f64) -> Option<Period> {
        if !(rate_hz.is_finite() && rate_hz > 0.0) {
            return None;
        }
        let mut best: Option<(f64, Period)> = None;
        for prescaler in [Prescaler::Div8, Prescaler::Div64] {
            let top = (TIMER_CLOCK_HZ / prescaler.divisor() / rate_hz).round();
            if !(1.0..=65_535.0).contains(&top) {
                continue;
            }
            let p = Period {
                top: top as u16,
                prescaler,
            };
            let err = (p.rate_hz() - rate_hz).abs();
            if best.is_none_or(|(e, _)| err < e) {
                best = Some((err, p));
            }
        }
        best.map(|(_, p)| p)
    }

    pub fn rate_hz(self) -> f64 {
        TIMER_CLOCK_HZ / self.prescaler.divisor() / self.top as f64
    }

    pub fn seconds(self) -> f64 {
        1.0 / self.rate_hz()
    }
}

/// Host-to-device commands.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Command {
    /// `V?`
    VersionQuery,
    /// `P` + query id.
    ClockQuery(u8),
    /// `S0`: stop pulses, reset the counter and the timer.
    Stop,
    /// `S1`: start pulses at the last `T=` rate.
    Start,
    /// `S2`: stop without resetting the counter.
    Pause,
    /// `T=` + top (u16 LE) + prescaler key; takes effect at the next `S1`.
    SetPeriod(Period),
    /// `N?`
    NameQuery,
    /// `N=` + 8 bytes + CRC-8/MAXIM as two uppercase hex digits.
    SetName([u8; 8]),
    /// `O=` + two u16 LE DAC values + a sequence byte.
    SetAnalog { a: u16, b: u16, seq: u8 },
}

impl Command {
    /// Appends the command's wire bytes to `out`.
    pub fn encode(&self, out: &mut Vec<u8>) {
        match *self {
            Command::VersionQuery => out.extend_from_slice(b"V?"),
            Command::ClockQuery(qi) => out.extend_from_slice(&[b'P', qi]),
            Command::Stop => out.extend_from_slice(b"S0"),
            Command::Start => out.extend_from_slice(b"S1"),
            Command::Pause => out.extend_from_slice(b"S2"),
            Command::SetPeriod(p) => {
                out.extend_from_slice(b"T=");
                out.extend_from_slice(&p.top.to_le_bytes());
                out.push(p.prescaler.key());
            }
            Command::NameQuery => out.extend_from_slice(b"N?"),
            Command::SetName(name) => {
                out.extend_from_slice(b"N=");
                out.extend_from_slice(&name);
                out.extend_from_slice(hex2(crc8_maxim(&name)).as_slice());
            }
            Command::SetAnalog { a, b, seq } => {
                out.extend_from_slice(b"O=");
                out.extend_from_slice(&a.to_le_bytes());
                out.extend_from_slice(&b.to_le_bytes());
                out.push(seq);
            }
        }
    }

    pub fn to_bytes(&self) -> Vec<u8> {
        let mut v = Vec::with_capacity(12);
        self.encode(&mut v);
        v
    }
}

/// Device-to-host replies.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Reply {
    /// `V`: firmware version, with the counter and timer at that moment.
    Version { version: u8, pulse: u32, count: u16 },
    /// `P`: answer to the clock query `qi`.
    Clock { qi: u8, pulse: u32, count: u16 },
}

impl Reply {
    /// Appends the framed packet to `out` (the device side).
    pub fn encode(&self, out: &mut Vec<u8>) {
        let (t, v, pulse, count) = match *self {
            Reply::Version {
                version,
                pulse,
                count,
            } => (b'V', version, pulse, count),
            Reply::Clock { qi, pulse, count } => (b'P', qi, pulse, count),
        };
        let mut payload = [0u8; REPLY_PAYLOAD];
        payload[0] = v;
        payload[1..5].copy_from_slice(&pulse.to_le_bytes());
        payload[5..7].copy_from_slice(&count.to_le_bytes());
        out.push(t);
        out.push(REPLY_PAYLOAD as u8);
        out.extend_from_slice(&payload);
        out.push(checksum(&payload));
    }

    pub fn to_bytes(&self) -> Vec<u8> {
        let mut v = Vec::with_capacity(10);
        self.encode(&mut v);
        v
    }
}

/// Sum of the bytes modulo 256.
pub fn checksum(payload: &[u8]) -> u8 {
    payload.iter().fold(0u8, |a, b| a.wrapping_add(*b))
}

/// CRC-8/MAXIM (Dallas 1-Wire): reflected polynomial 0x8C, initial value 0.
pub fn crc8_maxim(data: &[u8]) -> u8 {
    let mut crc = 0u8;
    for &b in data {
        let mut x = crc ^ b;
        for _ in 0..8 {
            x = if x & 1 != 0 { (x >> 1) ^ 0x8C } else { x >> 1 };
        }
        crc = x;
    }
    crc
}

fn hex2(v: u8) -> [u8; 2] {
    const H: &[u8; 16] = b"0123456789ABCDEF";
    [H[(v >> 4) as usize], H[(v & 15) as usize]]
}

/// Parses a name reply (8 name bytes and the CRC as two hex digits).
pub fn parse_name_reply(bytes: &[u8]) -> Result<[u8; 8], String> {
    if bytes.len() != 10 {
        return Err(format!("name reply of {} bytes, expected 10", bytes.len()));
    }
    let mut name = [0u8; 8];
    name.copy_from_slice(&bytes[..8]);
    let want = hex2(crc8_maxim(&name));
    if bytes[8..10] != want {
        return Err(format!(
            "name reply CRC {:?}, expected {:?}",
            String::from_utf8_lossy(&bytes[8..10]),
            String::from_utf8_lossy(&want)
        ));
    }
    Ok(name)
}

/// Why decoded bytes were discarded.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum IssueKind {
    /// A byte that starts no known packet (or command).
    UnknownByte(u8),
    /// A `P`/`V` header with a length other than 7.
    BadLength(u8),
    /// A packet whose checksum did not match: discarded whole.
    Checksum { expected: u8, found: u8 },
    /// A `T=` command with a prescaler key other than '1' or '2'.
    BadPrescaler(u8),
}

/// Bytes a decoder discarded, at `offset` in its stream.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct DecodeIssue {
    pub offset: u64,
    pub len: usize,
    pub kind: IssueKind,
}

impl std::fmt::Display for DecodeIssue {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.kind {
            IssueKind::UnknownByte(b) => write!(
                f,
                "byte offset {}: unexpected byte 0x{b:02x}, expected a 'P' or 'V' packet",
                self.offset
            ),
            IssueKind::BadLength(l) => write!(
                f,
                "byte offset {}: packet length {l}, expected 7",
                self.offset
            ),
            IssueKind::Checksum { expected, found } => write!(
                f,
                "byte offset {}: checksum 0x{found:02x}, expected 0x{expected:02x}; {}-byte packet discarded",
                self.offset, self.len
            ),
            IssueKind::BadPrescaler(k) => write!(
                f,
                "byte offset {}: prescaler key 0x{k:02x}, expected '1' or '2'",
                self.offset
            ),
        }
    }
}

/// What a decoder yields.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Decoded<T> {
    Item(T),
    Issue(DecodeIssue),
}

/// Host side: decodes the device's replies.
#[derive(Default)]
pub struct ReplyDecoder {
    buf: Vec<u8>,
    /// Stream offset of `buf[0]`.
    offset: u64,
}

impl ReplyDecoder {
    pub fn new() -> Self {
        Self::default()
    }

    /// Feeds bytes; decoded items go to `out`.
    pub fn push(&mut self, bytes: &[u8], out: &mut Vec<Decoded<Reply>>) {
        self.buf.extend_from_slice(bytes);
        let mut start = 0;
        loop {
            let b = &self.buf[start..];
            let Some(&t) = b.first() else { break };
            if t != b'P' && t != b'V' {
                out.push(Decoded::Issue(DecodeIssue {
                    offset: self.offset + start as u64,
                    len: 1,
                    kind: IssueKind::UnknownByte(t),
                }));
                start += 1;
                continue;
            }
            let Some(&len) = b.get(1) else { break };
            if len as usize != REPLY_PAYLOAD {
                out.push(Decoded::Issue(DecodeIssue {
                    offset: self.offset + start as u64,
                    len: 1,
                    kind: IssueKind::BadLength(len),
                }));
                start += 1;
                continue;
            }
            let total = 2 + REPLY_PAYLOAD + 1;
            if b.len() < total {
                break;
            }
            let payload = &b[2..2 + REPLY_PAYLOAD];
            let expected = checksum(payload);
            let found = b[2 + REPLY_PAYLOAD];
            if expected != found {
                out.push(Decoded::Issue(DecodeIssue {
                    offset: self.offset + start as u64,
                    len: total,
                    kind: IssueKind::Checksum { expected, found },
                }));
                start += total;
                continue;
            }
            let v = payload[0];
            let pulse = u32::from_le_bytes([payload[1], payload[2], payload[3], payload[4]]);
            let count = u16::from_le_bytes([payload[5], payload[6]]);
            out.push(Decoded::Item(if t == b'V' {
                Reply::Version {
                    version: v,
                    pulse,
                    count,
                }
            } else {
                Reply::Clock {
                    qi: v,
                    pulse,
                    count,
                }
            }));
            start += total;
        }
        self.buf.drain(..start);
        self.offset += start as u64;
    }

    /// Bytes consumed so far (the offset of the next byte).
    pub fn offset(&self) -> u64 {
        self.offset + self.buf.len() as u64
    }
}

/// Device side: decodes the host's commands.
#[derive(Default)]
pub struct CommandDecoder {
    buf: Vec<u8>,
    offset: u64,
}

impl CommandDecoder {
    pub fn new() -> Self {
        Self::default()
    }

    pub fn push(&mut self, bytes: &[u8], out: &mut Vec<Decoded<Command>>) {
        self.buf.extend_from_slice(bytes);
        let mut start = 0;
        loop {
            let b = &self.buf[start..];
            if b.is_empty() {
                break;
            }
            let at = self.offset + start as u64;
            let unknown = |out: &mut Vec<Decoded<Command>>| {
                out.push(Decoded::Issue(DecodeIssue {
                    offset: at,
                    len: 1,
                    kind: IssueKind::UnknownByte(b[0]),
                }))
            };
            // (bytes needed, command) or None when more bytes are needed.
            let parsed: Option<Result<(usize, Command), IssueKind>> = match b[0] {
                b'P' => b.get(1).map(|&qi| Ok((2, Command::ClockQuery(qi)))),
                b'V' | b'S' | b'T' | b'N' | b'O' => {
                    let Some(&c) = b.get(1) else { break };
                    match (b[0], c) {
                        (b'V', b'?') => Some(Ok((2, Command::VersionQuery))),
                        (b'S', b'0') => Some(Ok((2, Command::Stop))),
                        (b'S', b'1') => Some(Ok((2, Command::Start))),
                        (b'S', b'2') => Some(Ok((2, Command::Pause))),
                        (b'N', b'?') => Some(Ok((2, Command::NameQuery))),
                        (b'T', b'=') => {
                            if b.len() < 5 {
                                None
                            } else {
                                let top = u16::from_le_bytes([b[2], b[3]]);
                                match Prescaler::from_key(b[4]) {
                                    Some(prescaler) => {
                                        Some(Ok((5, Command::SetPeriod(Period { top, prescaler }))))
                                    }
                                    None => Some(Err(IssueKind::BadPrescaler(b[4]))),
                                }
                            }
                        }
                        (b'N', b'=') => {
                            if b.len() < 12 {
                                None
                            } else {
                                let mut name = [0u8; 8];
                                name.copy_from_slice(&b[2..10]);
                                Some(Ok((12, Command::SetName(name))))
                            }
                        }
                        (b'O', b'=') => {
                            if b.len() < 7 {
                                None
                            } else {
                                Some(Ok((
                                    7,
                                    Command::SetAnalog {
                                        a: u16::from_le_bytes([b[2], b[3]]),
                                        b: u16::from_le_bytes([b[4], b[5]]),
                                        seq: b[6],
                                    },
                                )))
                            }
                        }
                        _ => Some(Err(IssueKind::UnknownByte(b[0]))),
                    }
                }
                _ => Some(Err(IssueKind::UnknownByte(b[0]))),
            };
            match parsed {
                None => break,
                Some(Ok((n, c))) => {
                    out.push(Decoded::Item(c));
                    start += n;
                }
                Some(Err(IssueKind::UnknownByte(_))) => {
                    unknown(out);
                    start += 1;
                }
                Some(Err(kind)) => {
                    out.push(Decoded::Issue(DecodeIssue {
                        offset: at,
                        len: 1,
                        kind,
                    }));
                    start += 1;
                }
            }
        }
        self.buf.drain(..start);
        self.offset += start as u64;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn rate_30hz_is_prescaler_64_top_8333() {
        let p = Period::for_rate(30.0).unwrap();
        assert_eq!(
            p,
            Period {
                top: 8333,
                prescaler: Prescaler::Div64
            }
        );
        assert!((p.rate_hz() - 30.0012).abs() < 1e-4);
        // Fast rates pick the finer prescaler.
        let p = Period::for_rate(250.0).unwrap();
        assert_eq!(p.prescaler, Prescaler::Div8);
        assert_eq!(p.top, 8000);
        assert_eq!(Period::RESET.rate_hz(), 25.0);
        assert!(
            Period::for_rate(0.1).is_none(),
            "16e6/64/0.1 exceeds a u16 TOP"
        );
        assert!(Period::for_rate(f64::NAN).is_none());
    }

    #[test]
    fn commands_have_their_wire_bytes() {
        assert_eq!(Command::VersionQuery.to_bytes(), b"V?");
        assert_eq!(Command::ClockQuery(7).to_bytes(), [b'P', 7]);
        assert_eq!(
            Command::SetPeriod(Period {
                top: 8333,
                prescaler: Prescaler::Div64
            })
            .to_bytes(),
            [b'T', b'=', 0x8d, 0x20, b'2']
        );
        let n = Command::SetName(*b"voxcap01").to_bytes();
        assert_eq!(&n[..10], b"N=voxcap01");
        assert_eq!(parse_name_reply(&n[2..]).unwrap(), *b"voxcap01");
    }

    #[test]
    fn crc8_maxim_check_value() {
        // The catalogue check value of CRC-8/MAXIM-DOW over "123456789".
        assert_eq!(crc8_maxim(b"123456789"), 0xA1);
    }

    #[test]
    fn replies_round_trip_and_resync_after_garbage() {
        let mut stream = b"\x00zz".to_vec();
        Reply::Version {
            version: 14,
            pulse: 0,
            count: 0,
        }
        .encode(&mut stream);
        let mut bad = Reply::Clock {
            qi: 3,
            pulse: 1234,
            count: 77,
        }
        .to_bytes();
        bad[9] ^= 0xff;
        stream.extend_from_slice(&bad);
        Reply::Clock {
            qi: 4,
            pulse: 70_000,
            count: 8000,
        }
        .encode(&mut stream);
        let mut d = ReplyDecoder::new();
        let mut out = Vec::new();
        // One byte at a time: the decoder must not care how the port splits reads.
        for b in &stream {
            d.push(std::slice::from_ref(b), &mut out);
        }
        let items: Vec<_> = out
            .iter()
            .filter_map(|x| {
                if let Decoded::Item(r) = x {
                    Some(*r)
                } else {
                    None
                }
            })
            .collect();
        assert_eq!(
            items,
            vec![
                Reply::Version {
                    version: 14,
                    pulse: 0,
                    count: 0
                },
                Reply::Clock {
                    qi: 4,
                    pulse: 70_000,
                    count: 8000
                }
            ]
        );
        let issues: Vec<_> = out
            .iter()
            .filter_map(|x| {
                if let Decoded::Issue(i) = x {
                    Some(*i)
                } else {
                    None
                }
            })
            .collect();
        assert_eq!(issues.len(), 4);
        assert_eq!(issues[0].offset, 0);
        assert!(matches!(issues[3].kind, IssueKind::Checksum { .. }));
        assert_eq!(issues[3].offset, 13);
        assert!(issues[3].to_string().contains("byte offset 13"));
    }

    #[test]
    fn commands_decode_on_the_device_side() {
        let mut stream = Vec::new();
        for c in [
            Command::Stop,
            Command::SetPeriod(Period::for_rate(30.0).unwrap()),
            Command::Start,
            Command::ClockQuery(b'S'),
            Command::VersionQuery,
            Command::SetAnalog {
                a: 4095,
                b: 0,
                seq: 9,
            },
        ] {
            c.encode(&mut stream);
        }
        let mut d = CommandDecoder::new();
        let mut out = Vec::new();
        d.push(b"xx", &mut out);
        for chunk in stream.chunks(3) {
            d.push(chunk, &mut out);
        }
        let items: Vec<_> = out
            .iter()
            .filter_map(|x| {
                if let Decoded::Item(r) = x {
                    Some(*r)
                } else {
                    None
                }
            })
            .collect();
        assert_eq!(items.len(), 6);
        assert_eq!(
            items[3],
            Command::ClockQuery(b'S'),
            "a query id may be any byte, even a command letter"
        );
        assert_eq!(
            out.iter()
                .filter(|x| matches!(x, Decoded::Issue(_)))
                .count(),
            2
        );
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 2000, ..ProptestConfig::default() })]

        /// Arbitrary bytes never panic either decoder, and the buffer stays bounded.
        #[test]
        fn decoders_survive_any_bytes(data in proptest::collection::vec(any::<u8>(), 0..600), split in 1usize..32) {
            let mut r = ReplyDecoder::new();
            let mut c = CommandDecoder::new();
            let (mut ro, mut co) = (Vec::new(), Vec::new());
            for chunk in data.chunks(split) {
                r.push(chunk, &mut ro);
                c.push(chunk, &mut co);
                prop_assert!(r.buf.len() < 2 + REPLY_PAYLOAD + 1);
                prop_assert!(c.buf.len() < 12);
            }
            prop_assert_eq!(r.offset(), data.len() as u64);
        }

        /// Valid packets between random garbage are all recovered when the
        /// garbage holds no 'P' or 'V' (which could start a false packet).
        #[test]
        fn packets_survive_garbage(
            packets in proptest::collection::vec((any::<bool>(), any::<u8>(), any::<u32>(), any::<u16>()), 1..20),
            garbage in proptest::collection::vec(proptest::collection::vec(any::<u8>().prop_filter("not a packet start", |b| *b != b'P' && *b != b'V'), 0..5), 20),
        ) {
            let mut stream = Vec::new();
            let mut want = Vec::new();
            for (i, (v, x, pulse, count)) in packets.iter().enumerate() {
                stream.extend_from_slice(&garbage[i]);
                let r = if *v { Reply::Version { version: *x, pulse: *pulse, count: *count } } else { Reply::Clock { qi: *x, pulse: *pulse, count: *count } };
                r.encode(&mut stream);
                want.push(r);
            }
            let mut d = ReplyDecoder::new();
            let mut out = Vec::new();
            d.push(&stream, &mut out);
            let got: Vec<_> = out.iter().filter_map(|x| if let Decoded::Item(r) = x { Some(*r) } else { None }).collect();
            prop_assert_eq!(got, want);
        }
    }
}
