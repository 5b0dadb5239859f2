//! The excitation's recording (docs/files.md, "identification.mcap"): everything the fit needs, so that an
//! excitation run on a real machine can be fitted anywhere.
//!
//! - A metadata record `fbc.identification` whose key `header` holds [`Header`] as JSON: the role the run used
//!   (its text: J_n, g_dis, ε and the geometry the regressors need), T_s, the mode and the plant.
//! - Channel `/fbc/identification/samples`, message encoding `fbc.samples.v1`: blocks of consecutive cycles, each
//!   little-endian `u32 motors, u32 count`, then per cycle `u64 tick, u64 flags` and the state's θ, ω and the
//!   DOB's τ̂_dis (M f64 each). Every cycle is kept: the fit replays the DOB's filter over them.

use crate::IdentifyError;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::io::{BufWriter, Write};
use std::path::Path;

/// The torque held over the period before this state was not the one the previous cycle sent (a late or missing
/// command): the DOB's equation does not hold for this period.
pub const FLAG_COMMAND_LATE: u64 = 1;
/// The drives were in their safe stop.
pub const FLAG_STOPPED: u64 = 2;

const FORMAT: u32 = 1;
const METADATA: &str = "fbc.identification";
const TOPIC: &str = "/fbc/identification/samples";
const ENCODING: &str = "fbc.samples.v1";
const BLOCK: usize = 200;

/// What a recording says about itself.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Header {
    pub format: u32,
    pub motors: usize,
    pub sample_period_s: f64,
    /// The role's file as the run read it.
    pub role_toml: String,
    pub role_origin: String,
    /// `in-process`, `realtime` or `lockstep`.
    pub mode: String,
    /// Where the plant came from (a simulated plant's file, or what the user names the machine).
    pub plant: String,
    /// The excitation, as its builder describes it.
    pub excitation: serde_json::Value,
}

impl Header {
    pub fn new(
        motors: usize,
        sample_period_s: f64,
        role_toml: String,
        role_origin: String,
        mode: String,
        plant: String,
        excitation: serde_json::Value,
    ) -> Header {
        Header {
            format: FORMAT,
            motors,
            sample_period_s,
            role_toml,
            role_origin,
            mode,
            plant,
            excitation,
        }
    }
}

/// The cycles of a recording, flat: sample i's θ, ω and τ̂_dis are `data[3Mi..3M(i+1)]`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Samples {
    pub motors: usize,
    pub ticks: Vec<u64>,
    pub flags: Vec<u64>,
    data: Vec<f64>,
}

impl Samples {
    pub fn new(motors: usize) -> Self {
        Samples {
            motors,
            ..Default::default()
        }
    }

    pub fn len(&self) -> usize {
        self.ticks.len()
    }

    pub fn is_empty(&self) -> bool {
        self.ticks.is_empty()
    }

    pub fn push(&mut self, tick: u64, flags: u64, theta: &[f64], omega: &[f64], tau_dis: &[f64]) {
        self.ticks.push(tick);
        self.flags.push(flags);
        self.data.extend_from_slice(theta);
        self.data.extend_from_slice(omega);
        self.data.extend_from_slice(tau_dis);
    }

    fn at(&self, i: usize, which: usize) -> &[f64] {
        let m = self.motors;
        let base = 3 * m * i + which * m;
        &self.data[base..base + m]
    }

    pub fn theta(&self, i: usize) -> &[f64] {
        self.at(i, 0)
    }

    pub fn omega(&self, i: usize) -> &[f64] {
        self.at(i, 1)
    }

    pub fn tau_dis(&self, i: usize) -> &[f64] {
        self.at(i, 2)
    }
}

/// Writes a recording as the run goes, a block of cycles at a time.
pub struct Writer {
    out: mcap::Writer<BufWriter<std::fs::File>>,
    channel: u16,
    motors: usize,
    sample_period_s: f64,
    block: Vec<u8>,
    count: u32,
    first_tick: u64,
    sequence: u32,
    origin: String,
}

impl Writer {
    pub fn create(path: &Path, header: &Header) -> Result<Writer, IdentifyError> {
        let origin = path.display().to_string();
        let io = |e: std::io::Error| IdentifyError::Io {
            origin: origin.clone(),
            reason: e.to_string(),
        };
        let m = |e: mcap::McapError| IdentifyError::Io {
            origin: origin.clone(),
            reason: e.to_string(),
        };
        let file = std::fs::File::create(path).map_err(io)?;
        let mut out = mcap::Writer::new(BufWriter::new(file)).map_err(m)?;
        let json = serde_json::to_string(header).map_err(|e| IdentifyError::Io {
            origin: origin.clone(),
            reason: e.to_string(),
        })?;
        out.write_metadata(&mcap::records::Metadata {
            name: METADATA.into(),
            metadata: BTreeMap::from([("header".to_string(), json)]),
        })
        .map_err(m)?;
        let channel = out
            .add_channel(0, TOPIC, ENCODING, &BTreeMap::new())
            .map_err(m)?;
        Ok(Writer {
            out,
            channel,
            motors: header.motors,
            sample_period_s: header.sample_period_s,
            block: Vec::new(),
            count: 0,
            first_tick: 0,
            sequence: 0,
            origin,
        })
    }

    /// Adds one cycle.
    pub fn push(
        &mut self,
        tick: u64,
        flags: u64,
        theta: &[f64],
        omega: &[f64],
        tau_dis: &[f64],
    ) -> Result<(), IdentifyError> {
        if self.count == 0 {
            self.block.clear();
            self.block
                .extend_from_slice(&(self.motors as u32).to_le_bytes());
            self.block.extend_from_slice(&0u32.to_le_bytes());
            self.first_tick = tick;
        }
        self.block.extend_from_slice(&tick.to_le_bytes());
        self.block.extend_from_slice(&flags.to_le_bytes());
        for v in [theta, omega, tau_dis] {
            for x in &v[..self.motors] {
                self.block.extend_from_slice(&x.to_le_bytes());
            }
        }
        self.count += 1;
        if self.count as usize >= BLOCK {
            self.flush_block()?;
        }
        Ok(())
    }

    fn flush_block(&mut self) -> Result<(), IdentifyError> {
        if self.count == 0 {
            return Ok(());
        }
        self.block[4..8].copy_from_slice(&self.count.to_le_bytes());
        let time = (self.first_tick as f64 * self.sample_period_s * 1e9).round() as u64;
        let header = mcap::records::MessageHeader {
            channel_id: self.channel,
            sequence: self.sequence,
            log_time: time,
            publish_time: time,
        };
        self.out
            .write_to_known_channel(&header, &self.block)
            .map_err(|e| IdentifyError::Io {
                origin: self.origin.clone(),
                reason: e.to_string(),
            })?;
        self.sequence = self.sequence.wrapping_add(1);
        self.count = 0;
        Ok(())
    }

    /// Writes what is buffered and the file's summary.
    pub fn finish(mut self) -> Result<(), IdentifyError> {
        self.flush_block()?;
        self.out.finish().map_err(|e| IdentifyError::Io {
            origin: self.origin.clone(),
            reason: e.to_string(),
        })?;
        let mut inner = self.out.into_inner();
        inner.flush().map_err(|e| IdentifyError::Io {
            origin: self.origin.clone(),
            reason: e.to_string(),
        })
    }
}

/// Reads a recording: its header and every cycle in it, in tick order.
pub fn read(path: &Path) -> Result<(Header, Samples), IdentifyError> {
    let origin = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|e| IdentifyError::Io {
        origin: origin.clone(),
        reason: e.to_string(),
    })?;
    let bad = |problem: String| IdentifyError::Recording {
        origin: origin.clone(),
        problem,
    };
    let mut header: Option<Header> = None;
    let reader =
        mcap::read::LinearReader::new(&bytes).map_err(|e| bad(format!("not an MCAP file: {e}")))?;
    for record in reader {
        let record = record.map_err(|e| bad(format!("damaged: {e}")))?;
        if let mcap::records::Record::Metadata(m) = record
            && m.name == METADATA
        {
            let json = m
                .metadata
                .get("header")
                .ok_or_else(|| bad(format!("metadata {METADATA} has no key \"header\"")))?;
            let h: Header =
                serde_json::from_str(json).map_err(|e| bad(format!("metadata {METADATA}: {e}")))?;
            header = Some(h);
        }
    }
    let header = header.ok_or_else(|| {
        bad(format!(
            "no {METADATA} metadata: not an excitation's recording (make one with `rt-launch identify`)"
        ))
    })?;
    if header.format != FORMAT {
        return Err(bad(format!(
            "format {} (this build reads {FORMAT})",
            header.format
        )));
    }
    let m = header.motors;
    if m == 0 || !(header.sample_period_s.is_finite() && header.sample_period_s > 0.0) {
        return Err(bad(format!(
            "header: {} motors, sample period {} s",
            m, header.sample_period_s
        )));
    }
    let mut samples = Samples::new(m);
    let stream =
        mcap::MessageStream::new(&bytes).map_err(|e| bad(format!("not an MCAP file: {e}")))?;
    let per = 16 + 24 * m;
    let mut values = vec![0.0; 3 * m];
    for message in stream {
        let message = message.map_err(|e| bad(format!("damaged: {e}")))?;
        if message.channel.topic != TOPIC {
            continue;
        }
        if message.channel.message_encoding != ENCODING {
            return Err(bad(format!(
                "{TOPIC} is encoded as {}, not {ENCODING}",
                message.channel.message_encoding
            )));
        }
        let d = &message.data[..];
        let word = |at: usize| u32::from_le_bytes(d[at..at + 4].try_into().unwrap_or([0; 4]));
        if d.len() < 8 || word(0) as usize != m {
            return Err(bad(format!(
                "block {} is not of {m} motors",
                message.sequence
            )));
        }
        let count = word(4) as usize;
        if d.len() != 8 + count * per {
            return Err(bad(format!(
                "block {} is {} bytes, not {} for {count} cycles",
                message.sequence,
                d.len(),
                8 + count * per
            )));
        }
        for c in 0..count {
            let at = 8 + c * per;
            let u64_at = |o: usize| u64::from_le_bytes(d[o..o + 8].try_into().unwrap_or([0; 8]));
            let (tick, flags) = (u64_at(at), u64_at(at + 8));
            for (k, v) in values.iter_mut().enumerate() {
                *v = f64::from_le_bytes(
                    d[at + 16 + 8 * k..at + 24 + 8 * k]
                        .try_into()
                        .unwrap_or([0; 8]),
                );
            }
            if let Some(k) = values.iter().position(|v| !v.is_finite()) {
                return Err(bad(format!("tick {tick}: value {k} is not finite")));
            }
            if samples.ticks.last().is_some_and(|&last| tick <= last) {
                return Err(bad(format!("tick {tick} does not follow the one before")));
            }
            samples.push(
                tick,
                flags,
                &values[..m],
                &values[m..2 * m],
                &values[2 * m..],
            );
        }
    }
    Ok((header, samples))
}
