//! The LDS-01 (HLS-LFCD2) byte stream (its driver is `nodes/lds01-driver`, its emulator
//! `nodes/lds01-emulator`), as ROBOTIS's `hls_lfcd_lds_driver` reads it
//! (`src/hlds_laser_publisher.cpp`, `LFCDLaser::poll`, github.com/ROBOTIS-GIT/hls_lfcd_lds_driver):
//!
//! - 230400 baud, 8N1; the host writes `b` to start the motor and `e` to stop it.
//! - A revolution is 60 packets of 42 bytes. Packet k: `0xFA`, `0xA0 + k`, the motor speed
//!   (u16 LE, rpm × 10: ROBOTIS's `rpms = speed / 10`), six samples of 6 bytes {intensity u16
//!   LE, range mm u16 LE, 2 bytes not used}, and 2 trailing bytes (ROBOTIS checks none of
//!   them: its code says `//&& CRC check`, and neither does this decoder).
//! - Sample j of packet k is reading `6k + j`, which ROBOTIS stores at `ranges[359 − index]`
//!   (the device turns clockwise; `sensor_msgs/LaserScan` counts counter-clockwise).
//!
//! [`Decoder`] takes the stream in any chunks. It accepts a packet only when the next one's
//! header follows it 42 bytes on (or, once the stream pauses, on its own: [`Decoder::flush`]),
//! so a short packet, whose tail is the next packet's head, is found and dropped instead of
//! read as ranges; everything between accepted packets is counted, never a panic.
//! [`Assembler`] groups packets into revolutions and says what was missing.

/// The sync byte that starts every packet.
pub const SYNC: u8 = 0xFA;
/// The index byte of a revolution's first packet.
pub const INDEX0: u8 = 0xA0;
/// Packets per revolution.
pub const PACKETS: usize = 60;
/// Samples per packet.
pub const SAMPLES: usize = 6;
/// Bytes per packet.
pub const PACKET_LEN: usize = 42;
/// Readings per revolution (one per degree).
pub const READINGS: usize = PACKETS * SAMPLES;
/// The baud rate.
pub const BAUD: u32 = 230_400;
/// The command that starts the motor.
pub const START: u8 = b'b';
/// The command that stops it.
pub const STOP: u8 = b'e';

/// One packet: six readings.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Packet {
    /// 0..60: which sixth of a degree-block of the revolution.
    pub index: u8,
    /// Motor speed, rpm × 10.
    pub speed: u16,
    /// (intensity, range mm) of readings `6 index .. 6 index + 6`.
    pub samples: [(u16, u16); SAMPLES],
    /// Where its sync byte was in the stream (bytes since the decoder started).
    pub offset: u64,
}

impl Packet {
    /// The packet's 42 bytes (the 2 unused bytes of each sample and the 2 trailing bytes are
    /// written as zeros: nothing reads them).
    pub fn encode(&self) -> [u8; PACKET_LEN] {
        let mut b = [0u8; PACKET_LEN];
        b[0] = SYNC;
        b[1] = INDEX0 + self.index;
        b[2..4].copy_from_slice(&self.speed.to_le_bytes());
        for (j, (intensity, range)) in self.samples.iter().enumerate() {
            let at = 4 + 6 * j;
            b[at..at + 2].copy_from_slice(&intensity.to_le_bytes());
            b[at + 2..at + 4].copy_from_slice(&range.to_le_bytes());
        }
        b
    }

    fn parse(b: &[u8], offset: u64) -> Self {
        let u16_at = |i: usize| u16::from_le_bytes([b[i], b[i + 1]]);
        let mut samples = [(0, 0); SAMPLES];
        for (j, s) in samples.iter_mut().enumerate() {
            let at = 4 + 6 * j;
            *s = (u16_at(at), u16_at(at + 2));
        }
        Self {
            index: b[1] - INDEX0,
            speed: u16_at(2),
            samples,
            offset,
        }
    }
}

/// The 60 packets of one revolution, from readings in the device's order (index `6k + j`:
/// clockwise, `sensor_msgs/LaserScan` index `359 − index`) of (intensity, range mm).
pub fn encode_revolution(readings: &[(u16, u16); READINGS], speed: u16) -> Vec<u8> {
    let mut out = Vec::with_capacity(PACKETS * PACKET_LEN);
    for k in 0..PACKETS {
        let mut samples = [(0, 0); SAMPLES];
        samples.copy_from_slice(&readings[k * SAMPLES..(k + 1) * SAMPLES]);
        let p = Packet {
            index: k as u8,
            speed,
            samples,
            offset: 0,
        };
        out.extend_from_slice(&p.encode());
    }
    out
}

/// What the decoder threw away.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct DecodeCounts {
    /// Packets accepted.
    pub packets: u64,
    /// Headers (`0xFA`, a valid index) not followed by the next packet's header: a short or
    /// broken packet, or a data byte that looked like a header.
    pub bad_packets: u64,
    /// Bytes skipped looking for a header.
    pub skipped_bytes: u64,
}

/// The stream decoder (see the module doc).
#[derive(Debug, Default)]
pub struct Decoder {
    buf: Vec<u8>,
    /// Stream offset of `buf[0]`.
    base: u64,
    /// Whether the packet at `buf[0]` has been accepted on its own at a pause (so is not
    /// taken again when more bytes come).
    head_taken: bool,
    /// The counts.
    pub counts: DecodeCounts,
}

fn is_header(b: &[u8]) -> bool {
    b.len() >= 2 && b[0] == SYNC && (INDEX0..INDEX0 + PACKETS as u8).contains(&b[1])
}

fn next_index(i: u8) -> u8 {
    if i + 1 == INDEX0 + PACKETS as u8 {
        INDEX0
    } else {
        i + 1
    }
}

impl Decoder {
    /// A decoder at stream offset 0.
    pub fn new() -> Self {
        Self::default()
    }

    /// Bytes taken in so far.
    pub fn offset(&self) -> u64 {
        self.base + self.buf.len() as u64
    }

    /// Takes `bytes`; returns the packets now accepted, in order.
    pub fn push(&mut self, bytes: &[u8]) -> Vec<Packet> {
        self.buf.extend_from_slice(bytes);
        let mut out = Vec::new();
        let mut at = 0;
        loop {
            // Find a header.
            while at + 2 <= self.buf.len() && !is_header(&self.buf[at..]) {
                at += 1;
                self.counts.skipped_bytes += 1;
                self.head_taken = false;
            }
            if at + PACKET_LEN + 2 > self.buf.len() {
                break; // the packet, or the header after it, is not all in yet
            }
            let next = &self.buf[at + PACKET_LEN..at + PACKET_LEN + 2];
            if next[0] == SYNC && next[1] == next_index(self.buf[at + 1]) {
                if !self.head_taken {
                    out.push(Packet::parse(
                        &self.buf[at..at + PACKET_LEN],
                        self.base + at as u64,
                    ));
                    self.counts.packets += 1;
                }
                self.head_taken = false;
                at += PACKET_LEN;
            } else {
                // Not a whole packet: look for the next header from the byte after this one.
                if !self.head_taken {
                    self.counts.bad_packets += 1;
                }
                self.head_taken = false;
                at += 1;
            }
        }
        self.buf.drain(..at);
        self.base += at as u64;
        out
    }

    /// The stream paused: the packet waiting for its successor's header is accepted if it
    /// is all in (the last packet before the motor stops).
    pub fn flush(&mut self) -> Option<Packet> {
        if self.head_taken || self.buf.len() < PACKET_LEN || !is_header(&self.buf) {
            return None;
        }
        // Taken once: when more bytes come, `push` checks it against its successor again but
        // neither takes it twice nor counts it as bad.
        self.head_taken = true;
        self.counts.packets += 1;
        Some(Packet::parse(&self.buf[..PACKET_LEN], self.base))
    }
}

/// One revolution's readings, in `sensor_msgs/LaserScan` order (counter-clockwise from the
/// front), with what was missing.
#[derive(Debug, Clone, PartialEq)]
pub struct Revolution {
    /// (intensity, range mm) per degree; `None` where its packet did not come.
    pub readings: Vec<Option<(u16, u16)>>,
    /// The mean motor speed over its packets, rpm.
    pub rpm: f64,
    /// Packets that came (60 when whole).
    pub packets: usize,
    /// The stream offset of its first packet.
    pub offset: u64,
}

/// A revolution being filled.
#[derive(Debug)]
struct Filling {
    readings: Vec<Option<(u16, u16)>>,
    speed_sum: u64,
    packets: usize,
    last_index: u8,
    offset: u64,
}

/// Groups packets into revolutions: packet 0 starts one, and a revolution goes out when its
/// packet 59 comes or the next one starts.
#[derive(Debug, Default)]
pub struct Assembler {
    current: Option<Filling>,
}

impl Assembler {
    /// An empty assembler.
    pub fn new() -> Self {
        Self::default()
    }

    /// The revolution being filled, as it is (the stream ended).
    pub fn finish(&mut self) -> Option<Revolution> {
        let f = self.current.take()?;
        Some(Revolution {
            readings: f.readings,
            rpm: f.speed_sum as f64 / f.packets.max(1) as f64 / 10.0,
            packets: f.packets,
            offset: f.offset,
        })
    }

    /// Takes a packet; returns a revolution that is now complete (or cut short).
    pub fn push(&mut self, p: &Packet) -> Option<Revolution> {
        // A packet that does not follow the current one's last starts a new revolution.
        let starts = p.index == 0
            || self
                .current
                .as_ref()
                .is_none_or(|c| p.index <= c.last_index);
        let done = if starts { self.finish() } else { None };
        let c = self.current.get_or_insert_with(|| Filling {
            readings: vec![None; READINGS],
            speed_sum: 0,
            packets: 0,
            last_index: 0,
            offset: p.offset,
        });
        for (j, s) in p.samples.iter().enumerate() {
            let device = p.index as usize * SAMPLES + j;
            c.readings[READINGS - 1 - device] = Some(*s);
        }
        c.speed_sum += u64::from(p.speed);
        c.packets += 1;
        c.last_index = p.index;
        if done.is_some() {
            return done;
        }
        if p.index as usize == PACKETS - 1 {
            return self.finish();
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn readings(seed: u16) -> [(u16, u16); READINGS] {
        let mut r = [(0, 0); READINGS];
        for (i, x) in r.iter_mut().enumerate() {
            let i = i as u16;
            *x = (seed.wrapping_add(i), 120 + (i * 7 + seed) % 3380);
        }
        r
    }

    fn decode_all(bytes: &[u8], chunk: usize) -> (Vec<Revolution>, Decoder) {
        let mut d = Decoder::new();
        let mut a = Assembler::new();
        let mut revs = Vec::new();
        for c in bytes.chunks(chunk) {
            for p in d.push(c) {
                revs.extend(a.push(&p));
            }
        }
        if let Some(p) = d.flush() {
            revs.extend(a.push(&p));
        }
        revs.extend(a.finish());
        (revs, d)
    }

    #[test]
    fn a_revolution_round_trips_to_the_millimetre_in_any_chunking() {
        let r = readings(3);
        let bytes = encode_revolution(&r, 3000);
        assert_eq!(bytes.len(), 2520);
        for chunk in [1, 7, 42, 100, 2520] {
            let (revs, d) = decode_all(&bytes, chunk);
            assert_eq!(revs.len(), 1, "chunk {chunk}");
            assert_eq!(revs[0].packets, 60);
            assert_eq!(revs[0].rpm, 300.0);
            for (device, s) in r.iter().enumerate() {
                assert_eq!(revs[0].readings[359 - device], Some(*s));
            }
            assert_eq!(d.counts.bad_packets + d.counts.skipped_bytes, 0);
        }
    }

    #[test]
    fn garbage_and_a_short_packet_are_counted_and_the_rest_is_kept() {
        let mut bytes = vec![0x00, 0xFA, 0x13, 0xFA]; // garbage, one of them a false sync
        let rev = encode_revolution(&readings(1), 3000);
        bytes.extend_from_slice(&rev);
        let mut second = encode_revolution(&readings(2), 3000);
        second.drain(10 * PACKET_LEN + 20..10 * PACKET_LEN + 30); // packet 10 loses 10 bytes
        bytes.extend_from_slice(&second);
        let (revs, d) = decode_all(&bytes, 13);
        assert_eq!(revs.len(), 2);
        assert_eq!(revs[0].packets, 60);
        assert_eq!(revs[1].packets, 59, "packet 10 dropped, not misread");
        let r2 = readings(2);
        for k in (0..60).filter(|&k| k != 10) {
            for j in 0..6 {
                let device = k * 6 + j;
                assert_eq!(revs[1].readings[359 - device], Some(r2[device]));
            }
        }
        assert!(revs[1].readings[359 - 60].is_none());
        assert_eq!(d.counts.packets, 119);
        assert!(d.counts.bad_packets >= 1, "{:?}", d.counts);
        assert!(d.counts.skipped_bytes >= 4, "{:?}", d.counts);
    }

    #[test]
    fn random_bytes_never_panic_and_give_no_packets() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let bytes: Vec<u8> = (0..100_000).map(|_| rng.r#gen()).collect();
        let (revs, d) = decode_all(&bytes, 97);
        // A false packet needs a header and the next header 42 bytes on: about one in 2^32.
        assert!(revs.len() <= 1);
        assert!(d.counts.skipped_bytes > 90_000, "{:?}", d.counts);
    }
}
