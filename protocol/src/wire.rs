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
    /// Appends the record.
    fn put(&self, out: &mut Vec<u8>);
    /// Reads a record from exactly `SIZE` bytes.
    fn get(b: &[u8]) -> Result<Self, String>;
}

impl Wire for u8 {
    const SIZE: usize = 1;
    fn put(&self, out: &mut Vec<u8>) {
        out.push(*self);
    }
    fn get(b: &[u8]) -> Result<Self, String> {
        Ok(b[0])
    }
}

impl Wire for u32 {
    const SIZE: usize = 4;
    fn put(&self, out: &mut Vec<u8>) {
        out.extend_from_slice(&self.to_le_bytes());
    }
    fn get(b: &[u8]) -> Result<Self, String> {
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }
}

impl Wire for f64 {
    const SIZE: usize = 8;
    fn put(&self, out: &mut Vec<u8>) {
        out.extend_from_slice(&self.to_le_bytes());
    }
    fn get(b: &[u8]) -> Result<Self, String> {
        let mut a = [0u8; 8];
        a.copy_from_slice(&b[..8]);
        Ok(f64::from_le_bytes(a))
    }
}

impl Wire for [u8; MAX_AGENTS] {
    const SIZE: usize = MAX_AGENTS;
    fn put(&self, out: &mut Vec<u8>) {
        out.extend_from_slice(self);
    }
    fn get(b: &[u8]) -> Result<Self, String> {
        let mut a = [0u8; MAX_AGENTS];
        a.copy_from_slice(&b[..MAX_AGENTS]);
        Ok(a)
    }
}

fn put_offset(o: &Offset, out: &mut Vec<u8>) {
    out.extend_from_slice(&o.dx.to_le_bytes());
    out.extend_from_slice(&o.dy.to_le_bytes());
}

fn get_offset(b: &[u8]) -> Offset {
    Offset { dx: i16::from_le_bytes([b[0], b[1]]), dy: i16::from_le_bytes([b[2], b[3]]) }
}

impl Wire for LaneObservation {
    const SIZE: usize = 8 + 1 + 1 + MAX_AGENTS + 3 + 4 * MAX_PREY + 4 * MAX_AGENTS;
    fn put(&self, out: &mut Vec<u8>) {
        out.extend_from_slice(&self.reward.to_le_bytes());
        out.push(self.learn as u8);
        out.push(self.act as u8);
        out.extend_from_slice(&self.joint_action);
        out.push(self.obs.me);
        out.push(self.obs.predators);
        out.push(self.obs.prey_count);
        for o in &self.obs.prey {
            put_offset(o, out);
        }
        for o in &self.obs.others {
            put_offset(o, out);
        }
    }
    fn get(b: &[u8]) -> Result<Self, String> {
        let reward = f64::get(b)?;
        let learn = match b[8] {
            0 => Learn::Nothing,
            1 => Learn::Bootstrap,
            2 => Learn::Terminal,
            v => return Err(format!("learn value {v} is not 0, 1 or 2")),
        };
        let act = match b[9] {
            0 => false,
            1 => true,
            v => return Err(format!("act value {v} is not a boolean")),
        };
        let joint_action = <[u8; MAX_AGENTS]>::get(&b[10..])?;
        let o = 10 + MAX_AGENTS;
        let mut prey = [Offset::default(); MAX_PREY];
        for (k, x) in prey.iter_mut().enumerate() {
            *x = get_offset(&b[o + 3 + 4 * k..]);
        }
        let mut others = [Offset::default(); MAX_AGENTS];
        for (k, x) in others.iter_mut().enumerate() {
            *x = get_offset(&b[o + 3 + 4 * MAX_PREY + 4 * k..]);
        }
        let obs = Observation { me: b[o], predators: b[o + 1], prey_count: b[o + 2], prey, others };
        Ok(LaneObservation { reward, learn, act, joint_action, obs })
    }
}

impl Wire for LaneDecision {
    const SIZE: usize = 9;
    fn put(&self, out: &mut Vec<u8>) {
        out.push(self.greedy);
        self.value.put(out);
    }
    fn get(b: &[u8]) -> Result<Self, String> {
        Ok(LaneDecision { greedy: b[0], value: f64::get(&b[1..])? })
    }
}

impl Wire for LaneContribution {
    const SIZE: usize = 20;
    fn put(&self, out: &mut Vec<u8>) {
        self.current.put(out);
        self.next.put(out);
        out.extend_from_slice(&self.edges.to_le_bytes());
    }
    fn get(b: &[u8]) -> Result<Self, String> {
        let edges = u32::from_le_bytes(b[16..20].try_into().map_err(|_| "a contribution record is short".to_string())?);
        Ok(LaneContribution { current: f64::get(b)?, next: f64::get(&b[8..])?, edges })
    }
}

impl Wire for FactorHeader {
    const SIZE: usize = MAX_AGENTS + 2 + 4;
    fn put(&self, out: &mut Vec<u8>) {
        out.extend_from_slice(&self.scope);
        out.push(self.len);
        out.push(self.origin);
        self.offset.put(out);
    }
    fn get(b: &[u8]) -> Result<Self, String> {
        let len = b[MAX_AGENTS];
        if len as usize > MAX_AGENTS {
            return Err(format!("factor scope of {len} agents, at most {MAX_AGENTS} exist"));
        }
        Ok(FactorHeader {
            scope: <[u8; MAX_AGENTS]>::get(b)?,
            len,
            origin: b[MAX_AGENTS + 1],
            offset: u32::get(&b[MAX_AGENTS + 2..])?,
        })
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
            for x in v {
                x.put(buf);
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
                v.reserve(b.len() / T::SIZE);
                for c in b.chunks_exact(T::SIZE) {
                    v.push(T::get(c).map_err(E::custom)?);
                }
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
