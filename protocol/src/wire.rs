//! Per-lane arrays as one byte block each: the hot path of the codec.
//!
//! A message of a step carries arrays with one fixed-size record per lane. Serialised field by
//! field they cost the codec a call per field (≈10 µs for 100 lanes); written here as one
//! little-endian byte block they cost a copy. Used through `#[serde(with = "crate::wire::lanes")]`;
//! the block is checked on decoding (length, enum values), so a truncated or corrupt message is
//! an error, never a wrong record.

use serde::de::{Error as _, SeqAccess, Visitor};
use serde::{Deserializer, Serializer};

use crate::message::{FactorHeader, LaneContribution, LaneDecision, LaneObservation, Learn};
use world::grid::Offset;
use world::observation::Observation;
use world::{MAX_AGENTS, MAX_PREY};

/// A fixed-size record with a little-endian byte form.
pub trait Wire: Sized {
    /// Bytes per record.
    const SIZE: usize;
    /// Writes the record into exactly `SIZE` bytes (an array's block is sized once and each
    /// record fills its own chunk: appending field by field, every append checked the
    /// capacity, which made encoding the env-server's largest cost in a launch's test phases).
    fn write(&self, b: &mut [u8]);
    /// Whether exactly `SIZE` bytes hold a valid record (its enum values in range, say).
    fn check(_b: &[u8]) -> Result<(), String> {
        Ok(())
    }
    /// Reads a record from exactly `SIZE` bytes that [`Wire::check`] accepted.
    fn read(b: &[u8]) -> Self;
    /// Checks and reads a record from the first `SIZE` bytes of `b`.
    fn get(b: &[u8]) -> Result<Self, String> {
        if b.len() < Self::SIZE {
            return Err(format!("a record of {} bytes, {} expected", b.len(), Self::SIZE));
        }
        Self::check(b)?;
        Ok(Self::read(b))
    }
}

impl Wire for u8 {
    const SIZE: usize = 1;
    fn write(&self, b: &mut [u8]) {
        b[0] = *self;
    }
    fn read(b: &[u8]) -> Self {
        b[0]
    }
}

impl Wire for u32 {
    const SIZE: usize = 4;
    fn write(&self, b: &mut [u8]) {
        b[..4].copy_from_slice(&self.to_le_bytes());
    }
    fn read(b: &[u8]) -> Self {
        u32::from_le_bytes([b[0], b[1], b[2], b[3]])
    }
}

impl Wire for f64 {
    const SIZE: usize = 8;
    fn write(&self, b: &mut [u8]) {
        b[..8].copy_from_slice(&self.to_le_bytes());
    }
    fn read(b: &[u8]) -> Self {
        let mut a = [0u8; 8];
        a.copy_from_slice(&b[..8]);
        f64::from_le_bytes(a)
    }
}

impl Wire for [u8; MAX_AGENTS] {
    const SIZE: usize = MAX_AGENTS;
    fn write(&self, b: &mut [u8]) {
        b[..MAX_AGENTS].copy_from_slice(self);
    }
    fn read(b: &[u8]) -> Self {
        let mut a = [0u8; MAX_AGENTS];
        a.copy_from_slice(&b[..MAX_AGENTS]);
        a
    }
}

fn get_offset(b: &[u8]) -> Offset {
    Offset { dx: i16::from_le_bytes([b[0], b[1]]), dy: i16::from_le_bytes([b[2], b[3]]) }
}

/// Writes offsets into `b`, four bytes each.
fn put_offsets(offsets: &[Offset], b: &mut [u8]) {
    for (o, c) in offsets.iter().zip(b.chunks_exact_mut(4)) {
        c[..2].copy_from_slice(&o.dx.to_le_bytes());
        c[2..].copy_from_slice(&o.dy.to_le_bytes());
    }
}

impl Wire for LaneObservation {
    const SIZE: usize = 8 + 1 + 1 + MAX_AGENTS + 3 + 4 * MAX_PREY + 4 * MAX_AGENTS;
    fn write(&self, b: &mut [u8]) {
        let b = &mut b[..Self::SIZE];
        b[..8].copy_from_slice(&self.reward.to_le_bytes());
        b[8] = self.learn as u8;
        b[9] = self.act as u8;
        b[10..10 + MAX_AGENTS].copy_from_slice(&self.joint_action);
        let o = 10 + MAX_AGENTS;
        b[o] = self.obs.me;
        b[o + 1] = self.obs.predators;
        b[o + 2] = self.obs.prey_count;
        let (prey, others) = b[o + 3..].split_at_mut(4 * MAX_PREY);
        put_offsets(&self.obs.prey, prey);
        put_offsets(&self.obs.others, others);
    }
    fn check(b: &[u8]) -> Result<(), String> {
        match b.get(8..10) {
            None => Err("a short observation record".into()),
            Some(&[learn, _]) if learn > 2 => Err(format!("learn value {learn} is not 0, 1 or 2")),
            Some(&[_, act]) if act > 1 => Err(format!("act value {act} is not a boolean")),
            Some(_) => Ok(()),
        }
    }
    fn read(b: &[u8]) -> Self {
        let b = &b[..Self::SIZE];
        let reward = f64::read(b);
        let learn = match b[8] {
            0 => Learn::Nothing,
            1 => Learn::Bootstrap,
            _ => Learn::Terminal,
        };
        let act = b[9] == 1;
        let joint_action = <[u8; MAX_AGENTS]>::read(&b[10..]);
        let o = 10 + MAX_AGENTS;
        let (prey_bytes, others_bytes) = b[o + 3..].split_at(4 * MAX_PREY);
        let mut prey = [Offset::default(); MAX_PREY];
        for (x, c) in prey.iter_mut().zip(prey_bytes.chunks_exact(4)) {
            *x = get_offset(c);
        }
        let mut others = [Offset::default(); MAX_AGENTS];
        for (x, c) in others.iter_mut().zip(others_bytes.chunks_exact(4)) {
            *x = get_offset(c);
        }
        let obs = Observation { me: b[o], predators: b[o + 1], prey_count: b[o + 2], prey, others };
        LaneObservation { reward, learn, act, joint_action, obs }
    }
}

impl Wire for LaneDecision {
    const SIZE: usize = 9;
    fn write(&self, b: &mut [u8]) {
        b[0] = self.greedy;
        self.value.write(&mut b[1..]);
    }
    fn read(b: &[u8]) -> Self {
        LaneDecision { greedy: b[0], value: f64::read(&b[1..]) }
    }
}

impl Wire for LaneContribution {
    const SIZE: usize = 20;
    fn write(&self, b: &mut [u8]) {
        self.current.write(b);
        self.next.write(&mut b[8..]);
        self.edges.write(&mut b[16..]);
    }
    fn read(b: &[u8]) -> Self {
        LaneContribution { current: f64::read(b), next: f64::read(&b[8..]), edges: u32::read(&b[16..]) }
    }
}

impl Wire for FactorHeader {
    const SIZE: usize = MAX_AGENTS + 2 + 4;
    fn write(&self, b: &mut [u8]) {
        b[..MAX_AGENTS].copy_from_slice(&self.scope);
        b[MAX_AGENTS] = self.len;
        b[MAX_AGENTS + 1] = self.origin;
        self.offset.write(&mut b[MAX_AGENTS + 2..]);
    }
    fn check(b: &[u8]) -> Result<(), String> {
        let len = *b.get(MAX_AGENTS).ok_or("a short factor header")?;
        if len as usize > MAX_AGENTS {
            return Err(format!("factor scope of {len} agents, at most {MAX_AGENTS} exist"));
        }
        Ok(())
    }
    fn read(b: &[u8]) -> Self {
        FactorHeader {
            scope: <[u8; MAX_AGENTS]>::read(b),
            len: b[MAX_AGENTS],
            origin: b[MAX_AGENTS + 1],
            offset: u32::read(&b[MAX_AGENTS + 2..]),
        }
    }
}

thread_local! {
    /// The spare buffers decoding takes its arrays from (see [`with_spares`]).
    static DECODE_SPARES: std::cell::RefCell<crate::Spares> = std::cell::RefCell::new(crate::Spares::default());
    /// The byte block an array is written to before the serializer copies it.
    static ENCODE_SCRATCH: std::cell::RefCell<Vec<u8>> = const { std::cell::RefCell::new(Vec::new()) };
}

/// Runs `f` (a decode) with its lane arrays taken from `spares` instead of fresh allocations:
/// how a process decodes a step's message into the buffers of the messages it has consumed.
pub fn with_spares<R>(spares: &mut crate::Spares, f: impl FnOnce() -> R) -> R {
    DECODE_SPARES.with(|d| std::mem::swap(&mut *d.borrow_mut(), spares));
    let r = f();
    DECODE_SPARES.with(|d| std::mem::swap(&mut *d.borrow_mut(), spares));
    r
}

/// Decodes a boxed message body ([`Factors`](crate::Factors), say) into a spare box (see
/// [`with_spares`]).
pub fn boxed<'de, D: Deserializer<'de>, T: crate::outbox::Boxed + serde::Deserialize<'de>>(
    d: D,
) -> Result<Box<T>, D::Error> {
    let fields = T::deserialize(d)?;
    let spare = DECODE_SPARES.with(|s| s.try_borrow_mut().ok().and_then(|mut s| s.spare_box::<T>()));
    Ok(match spare {
        Some(mut b) => {
            *b = fields;
            b
        }
        None => Box::new(fields),
    })
}

/// `#[serde(with = "crate::wire::lanes")]` for a `Vec<T: Wire>`.
pub mod lanes {
    use super::*;
    use crate::Spare;

    /// Writes the array as one byte block.
    pub fn serialize<T: Wire, S: Serializer>(v: &[T], s: S) -> Result<S::Ok, S::Error> {
        ENCODE_SCRATCH.with(|scratch| {
            // A nested use (a serializer calling back into here) gets a fresh buffer.
            let mut own = Vec::new();
            let mut guard = scratch.try_borrow_mut();
            let buf = match guard.as_mut() {
                Ok(b) => &mut **b,
                Err(_) => &mut own,
            };
            buf.clear();
            buf.resize(v.len() * T::SIZE, 0);
            for (x, b) in v.iter().zip(buf.chunks_exact_mut(T::SIZE)) {
                x.write(b);
            }
            s.serialize_bytes(buf)
        })
    }

    /// Reads an array written by [`serialize`].
    pub fn deserialize<'de, T: Wire, D: Deserializer<'de>>(d: D) -> Result<Vec<T>, D::Error>
    where
        Vec<T>: Spare,
    {
        struct V<T>(std::marker::PhantomData<T>);
        impl<'de, T: Wire> Visitor<'de> for V<T>
        where
            Vec<T>: Spare,
        {
            type Value = Vec<T>;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                write!(f, "a byte block of {}-byte lane records", T::SIZE)
            }
            fn visit_bytes<E: serde::de::Error>(self, b: &[u8]) -> Result<Vec<T>, E> {
                if !b.len().is_multiple_of(T::SIZE) {
                    return Err(E::custom(format!("{} bytes are not whole {}-byte lane records", b.len(), T::SIZE)));
                }
                let mut v: Vec<T> =
                    DECODE_SPARES.with(|d| d.try_borrow_mut().map(|mut s| s.take()).unwrap_or_default());
                // Checked first, then read straight into place: reading a `Result` per record
                // and pushing it moved every record twice (observations are 125 bytes).
                for c in b.chunks_exact(T::SIZE) {
                    T::check(c).map_err(E::custom)?;
                }
                v.extend(b.chunks_exact(T::SIZE).map(T::read));
                Ok(v)
            }
            fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Vec<T>, A::Error> {
                let mut b = Vec::new();
                while let Some(x) = seq.next_element::<u8>()? {
                    b.push(x);
                }
                self.visit_bytes(&b)
            }
        }
        d.deserialize_bytes(V(std::marker::PhantomData)).map_err(|e| D::Error::custom(format!("lane array: {e}")))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::message::{Header, Message, Observations};

    /// The record's bytes, field by field as the format is defined (the layout a process of
    /// an earlier build reads): little-endian reward, learn, act, joint action, me,
    /// predators, prey count, every prey offset, every predator offset (dx, dy each).
    fn reference_record(lo: &LaneObservation) -> Vec<u8> {
        let mut v = lo.reward.to_le_bytes().to_vec();
        v.extend([lo.learn as u8, lo.act as u8]);
        v.extend(lo.joint_action);
        v.extend([lo.obs.me, lo.obs.predators, lo.obs.prey_count]);
        for o in lo.obs.prey.iter().chain(&lo.obs.others) {
            v.extend(o.dx.to_le_bytes());
            v.extend(o.dy.to_le_bytes());
        }
        v
    }

    #[test]
    fn an_observation_record_has_the_layout_of_the_format() {
        let mut lo = LaneObservation::idle();
        for k in 0..200u16 {
            let x = k as i16;
            lo.reward = -0.25 * k as f64;
            lo.learn = [Learn::Nothing, Learn::Bootstrap, Learn::Terminal][k as usize % 3];
            lo.act = k % 2 == 0;
            lo.joint_action = std::array::from_fn(|a| (a as u16 * 7 + k) as u8 % 5);
            lo.obs.me = (k % 16) as u8;
            lo.obs.predators = 1 + (k % 16) as u8;
            lo.obs.prey_count = 1 + (k % 8) as u8;
            lo.obs.prey = std::array::from_fn(|p| Offset { dx: x - p as i16 * 300, dy: p as i16 - x });
            lo.obs.others = std::array::from_fn(|p| Offset { dx: p as i16 * 1000 - x, dy: x * 3 - p as i16 });
            let mut bytes = vec![0; LaneObservation::SIZE];
            lo.write(&mut bytes);
            assert_eq!(bytes, reference_record(&lo), "record {k}");
            assert_eq!(LaneObservation::get(&bytes), Ok(lo));
        }
        assert!(LaneObservation::get(&[0; LaneObservation::SIZE - 1]).is_err());
    }

    /// The other lane records, byte by byte as the format defines them.
    #[test]
    fn the_other_records_have_the_layout_of_the_format() {
        fn bytes_of<T: Wire>(x: &T) -> Vec<u8> {
            let mut b = vec![0xAA; T::SIZE];
            x.write(&mut b);
            b
        }
        let d = LaneDecision { greedy: 3, value: -2.5 };
        assert_eq!(bytes_of(&d), [&[3][..], &(-2.5f64).to_le_bytes()].concat());
        let c = LaneContribution { current: 1.25, next: -7.0, edges: 0x0102_0304 };
        assert_eq!(bytes_of(&c), [&1.25f64.to_le_bytes()[..], &(-7.0f64).to_le_bytes(), &[4, 3, 2, 1]].concat());
        let mut scope = [0u8; MAX_AGENTS];
        scope[..2].copy_from_slice(&[1, 4]);
        let h = FactorHeader { scope, len: 2, origin: 9, offset: 70_000 };
        assert_eq!(bytes_of(&h), [&scope[..], &[2, 9], &70_000u32.to_le_bytes()].concat());
        for (bytes, record) in [(bytes_of(&d), "decision"), (bytes_of(&c), "contribution"), (bytes_of(&h), "factor")] {
            assert!(!bytes.contains(&0xAA), "the {record} record writes every byte");
        }
        assert_eq!(LaneDecision::get(&bytes_of(&d)), Ok(d));
        assert_eq!(LaneContribution::get(&bytes_of(&c)), Ok(c));
        assert_eq!(FactorHeader::get(&bytes_of(&h)), Ok(h));
        let mut bad = bytes_of(&h);
        bad[MAX_AGENTS] = MAX_AGENTS as u8 + 1;
        assert!(FactorHeader::get(&bad).is_err());
    }

    #[test]
    fn lane_records_round_trip_and_bad_bytes_are_errors() {
        let mut lo = LaneObservation::idle();
        lo.reward = -0.5;
        lo.learn = Learn::Terminal;
        lo.act = true;
        lo.joint_action[1] = 3;
        lo.obs = Observation::with_prey(1, 2, Offset { dx: -3, dy: 4 });
        lo.obs.prey_count = 2;
        lo.obs.prey[1] = Offset { dx: 2, dy: -1 };
        lo.obs.others[0] = Offset { dx: 2, dy: -5 };
        let msg = Message::Observations(Observations {
            header: Header::new(9, 1, 2),
            to: 1,
            lane_ids: vec![3, 7],
            lanes: vec![lo, LaneObservation::idle()],
            plan: Some(crate::PlanPart {
                local_to: 0b1,
                bundle_from: 0b1100,
                bundle_to: 0,
                scope: 0b1001,
                actions_from: 0b1000,
                ..crate::PlanPart::default()
            }),
            max_plus_iterations: 3,
            last: true,
        });
        let bytes = crate::codec::encode(&msg, "test").unwrap();
        let back: Message = crate::codec::decode(&bytes, "test").unwrap();
        assert_eq!(back, msg);
        // Corrupt the `learn` byte of the first lane record.
        let at = bytes.windows(8).position(|w| w == (-0.5f64).to_le_bytes()).unwrap() + 8;
        let mut bad = bytes.clone();
        bad[at] = 7;
        let err = crate::codec::decode::<Message>(&bad, "test").unwrap_err().to_string();
        assert!(err.contains("learn value 7"), "{err}");
        assert!(crate::codec::decode::<Message>(&bytes[..bytes.len() - 5], "test").is_err());
    }
}
