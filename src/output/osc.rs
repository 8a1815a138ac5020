//! OSC 1.0 encoding (and decoding, for tests and tools): messages with
//! string, float32 and int32 arguments, and bundles. Every field is padded to
//! 4 bytes, numbers are big-endian.

/// One OSC argument.
#[derive(Clone, Debug, PartialEq)]
pub enum Arg {
    Str(String),
    F32(f32),
    I32(i32),
}

/// One OSC message.
#[derive(Clone, Debug, PartialEq)]
pub struct Message {
    pub address: String,
    pub args: Vec<Arg>,
}

fn push_str(out: &mut Vec<u8>, s: &str) {
    out.extend_from_slice(s.as_bytes());
    let pad = 4 - s.len() % 4; // at least one NUL
    out.extend(std::iter::repeat_n(0, pad));
}

impl Message {
    pub fn new(address: &str, args: Vec<Arg>) -> Self {
        Self {
            address: address.to_string(),
            args,
        }
    }

    pub fn encode_into(&self, out: &mut Vec<u8>) {
        push_str(out, &self.address);
        let mut tags = String::from(",");
        for a in &self.args {
            tags.push(match a {
                Arg::Str(_) => 's',
                Arg::F32(_) => 'f',
                Arg::I32(_) => 'i',
            });
        }
        push_str(out, &tags);
        for a in &self.args {
            match a {
                Arg::Str(s) => push_str(out, s),
                Arg::F32(v) => out.extend_from_slice(&v.to_be_bytes()),
                Arg::I32(v) => out.extend_from_slice(&v.to_be_bytes()),
            }
        }
    }
}

/// A bundle of messages, time tag "immediately".
pub fn encode_bundle(messages: &[Message], out: &mut Vec<u8>) {
    out.clear();
    push_str(out, "#bundle");
    out.extend_from_slice(&1u64.to_be_bytes());
    let mut m = Vec::with_capacity(128);
    for msg in messages {
        m.clear();
        msg.encode_into(&mut m);
        out.extend_from_slice(&(m.len() as i32).to_be_bytes());
        out.extend_from_slice(&m);
    }
}

/// An OSC packet that does not decode, with the byte offset where it went wrong.
#[derive(Debug, PartialEq, Eq, thiserror::Error)]
#[error("OSC packet, byte {offset}: {message}")]
pub struct DecodeError {
    pub offset: usize,
    pub message: String,
}

struct Reader<'a> {
    b: &'a [u8],
    at: usize,
    base: usize,
}

impl Reader<'_> {
    fn err(&self, message: impl Into<String>) -> DecodeError {
        DecodeError {
            offset: self.base + self.at,
            message: message.into(),
        }
    }

    fn str(&mut self) -> Result<String, DecodeError> {
        let rest = &self.b[self.at..];
        let end = rest
            .iter()
            .position(|&c| c == 0)
            .ok_or_else(|| self.err("string without a NUL terminator"))?;
        let s = std::str::from_utf8(&rest[..end]).map_err(|_| self.err("string is not UTF-8"))?;
        let padded = (end / 4 + 1) * 4;
        if padded > rest.len() {
            return Err(self.err("string padding runs past the end"));
        }
        let s = s.to_string();
        self.at += padded;
        Ok(s)
    }

    fn word(&mut self) -> Result<[u8; 4], DecodeError> {
        let w = self
            .b
            .get(self.at..self.at + 4)
            .ok_or_else(|| self.err("a 4-byte argument runs past the end"))?;
        self.at += 4;
        Ok([w[0], w[1], w[2], w[3]])
    }
}

/// Decodes a packet: one message, or a bundle of messages (nested bundles flattened).
pub fn decode(packet: &[u8]) -> Result<Vec<Message>, DecodeError> {
    let mut out = Vec::new();
    decode_at(packet, 0, &mut out, 0)?;
    Ok(out)
}

fn decode_at(
    b: &[u8],
    base: usize,
    out: &mut Vec<Message>,
    depth: usize,
) -> Result<(), DecodeError> {
    let mut r = Reader { b, at: 0, base };
    if depth > 8 {
        return Err(r.err("bundles nested deeper than 8"));
    }
    if b.starts_with(b"#bundle\0") {
        r.at = 8;
        r.word()?;
        r.word()?; // time tag
        while r.at < b.len() {
            let len = i32::from_be_bytes(r.word()?);
            if len < 0 || len % 4 != 0 || r.at + len as usize > b.len() {
                return Err(r.err(format!("bundle element size {len} does not fit")));
            }
            let start = r.at;
            decode_at(
                &b[start..start + len as usize],
                base + start,
                out,
                depth + 1,
            )?;
            r.at += len as usize;
        }
        return Ok(());
    }
    let address = r.str()?;
    if !address.starts_with('/') {
        return Err(DecodeError {
            offset: base,
            message: format!("address \"{address}\" does not start with '/'"),
        });
    }
    let tags = r.str()?;
    let Some(tags) = tags.strip_prefix(',') else {
        return Err(r.err("type tags do not start with ','"));
    };
    let mut args = Vec::new();
    for t in tags.chars() {
        args.push(match t {
            's' => Arg::Str(r.str()?),
            'f' => Arg::F32(f32::from_be_bytes(r.word()?)),
            'i' => Arg::I32(i32::from_be_bytes(r.word()?)),
            other => return Err(r.err(format!("unsupported type tag '{other}'"))),
        });
    }
    out.push(Message { address, args });
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn known_bytes() {
        // The OSC 1.0 spec's example: "/oscillator/4/frequency" ,f 440.0
        let mut out = Vec::new();
        Message::new("/oscillator/4/frequency", vec![Arg::F32(440.0)]).encode_into(&mut out);
        let mut expect = b"/oscillator/4/frequency\0,f\0\0".to_vec();
        expect.extend_from_slice(&[0x43, 0xdc, 0x00, 0x00]);
        assert_eq!(out, expect);
    }

    #[test]
    fn bundle_round_trip() {
        let msgs = vec![
            Message::new("/VMC/Ext/OK", vec![Arg::I32(1)]),
            Message::new(
                "/VMC/Ext/Bone/Pos",
                vec![Arg::Str("Hips".into()), Arg::F32(0.5), Arg::F32(-1.0)],
            ),
        ];
        let mut b = Vec::new();
        encode_bundle(&msgs, &mut b);
        assert_eq!(decode(&b).unwrap(), msgs);
    }

    proptest! {
        #[test]
        fn decode_never_panics(bytes in proptest::collection::vec(any::<u8>(), 0..200)) {
            let _ = decode(&bytes);
        }

        #[test]
        fn errors_name_an_offset_inside_the_packet(cut in 0usize..60) {
            let mut b = Vec::new();
            encode_bundle(&[Message::new("/VMC/Ext/Root/Pos", vec![Arg::Str("root".into()), Arg::F32(1.0), Arg::F32(2.0)])], &mut b);
            let cut = cut.min(b.len() - 1);
            if let Err(e) = decode(&b[..cut]) {
                prop_assert!(e.offset <= cut);
            }
        }
    }
}
