//! The iceoryx2 wiring every fbc process shares: the instance (an isolation domain), the services with their QoS,
//! and the clean-up of what dead processes left behind.
//!
//! Each service is opened by exactly one function here, so every process asks for the same QoS and whichever comes
//! first creates it. Payloads are the [`fbc_contract`] types; their type names carry `M`, so a process built for
//! another motor count is refused at open (`IncompatibleTypes`) rather than misreading memory.
//!
//! | service | payload | from → to | QoS, and why |
//! | --- | --- | --- | --- |
//! | `fbc/motor_state` | [`MotorState`] | hal-sim → rt-core, supervisor | history 1, buffer 1: only the latest matters |
//! | `fbc/motor_state_wake` | event ([`crate::wake`]) | hal-sim → rt-core (`--wait event`) | one notification per tick |
//! | `fbc/torque` | [`TorqueCommand`] | rt-core → hal-sim | buffer 1, safe overflow: never blocks rt-core |
//! | `fbc/telemetry` | [`Telemetry`] | rt-core → supervisor, launcher, rt-jitter | buffer [`record_buffer`] (2 MiB of records, 1024–16384): recorders read in batches |
//! | `fbc/plan` | [`Plan`] | supervisor → rt-core | history 1, buffer 1: latest wins; a late rt-core gets it at once |
//! | `hal/status` | [`HalStatus`] | hal-sim → launcher, supervisor, rt-jitter | like telemetry |
//! | `fbc/lockstep_word` | [`LockstepWord`] | supervisor → rt-core | lockstep only: history 1, latest wins |
//! | `fbc/recorder_mark` | [`RecorderMark`] | launcher → hal-sim | lockstep only: history 1, latest wins |
//! | `hal/control` | [`HalRequest`] → [`TextReply`] | CLI, launcher → hal-sim | request-response |
//! | `supervisor/cli` | [`CliRequest`] → [`TextReply`] | CLI, launcher → supervisor | request-response |

use crate::wake;
use fbc_contract::{
    CliRequest, HalRequest, HalStatus, LockstepWord, MotorState, Plan, RecorderMark, Telemetry,
    TextReply, TorqueCommand,
};
use iceoryx2::node::{NodeState, NodeView};
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::{event, publish_subscribe, request_response};
use std::path::PathBuf;

/// The motor count of the process binaries by default: the paper's three arms. The libraries are generic in `M`;
/// the binaries are built for each of [`MOTOR_COUNTS`] and run the one their role or plant file has.
pub const MOTORS: usize = 18;

/// The motor counts the process binaries are built for: two 3-joint robots from URDF (the bilateral system,
/// docs/robots.md), the paper's three arms, and the paper's role for 12 and 48 arms (docs/plans.md).
pub const MOTOR_COUNTS: [usize; 4] = [6, 18, 72, 288];

/// Why a machine of `motors` motors cannot run on the processes.
pub fn unsupported_motors(motors: usize) -> String {
    format!(
        "{motors} motors: the real-time processes are built for {} (two 3-joint robots from URDF, or the paper's \
         role for 3, 12 or 48 arms); use --mode in-process",
        MOTOR_COUNTS.map(|m| m.to_string()).join(", ")
    )
}

/// Default instance name of the CLIs.
pub const DEFAULT_INSTANCE: &str = "fbc";

/// The fewest records a recorder's subscriber buffers between two reads (0.1 s at 10 kHz), however large they are.
pub const RECORD_BUFFER: usize = 1024;

/// The most (1.6 s at 10 kHz).
pub const RECORD_BUFFER_MAX: usize = 16 * 1024;

/// What one recorder's buffer of one record stream may hold \[bytes\]. A recorder that the host keeps from its CPU
/// for longer than its buffer loses records: the bilateral system's run in CI lost a 62-ms stretch with 1024
/// records (0.1 s) of buffer, on a host that stalled hal-sim for 775 ms in 16 s. Small records get more of them.
/// The publisher's segment is sized for six subscribers' buffers, and hal-sim and rt-core lock their memory, so
/// every MiB here is six faulted in at start-up: 8 MiB made the paper's lockstep run start about 100 ms later
/// (`lockstep_at_pace_1_takes_real_time`); 2 MiB keeps each segment near 12 MiB.
pub const RECORD_BUFFER_BYTES: usize = 2 << 20;

/// How many records of type `T` a recorder's subscriber buffers: [`RECORD_BUFFER_BYTES`] of them, at least
/// [`RECORD_BUFFER`] and at most [`RECORD_BUFFER_MAX`]: 4946 statuses and 3449 telemetry records at the bilateral
/// system's 6 motors (0.49 and 0.34 s at 10 kHz), 2097 and 1560 at the paper's 18, 1024 of each at 288.
pub const fn record_buffer<T>() -> usize {
    let size = std::mem::size_of::<T>();
    let n = RECORD_BUFFER_BYTES / if size == 0 { 1 } else { size };
    if n < RECORD_BUFFER {
        RECORD_BUFFER
    } else if n > RECORD_BUFFER_MAX {
        RECORD_BUFFER_MAX
    } else {
        n
    }
}

pub type Publisher<T> = iceoryx2::port::publisher::Publisher<ipc::Service, T, ()>;
pub type Subscriber<T> = iceoryx2::port::subscriber::Subscriber<ipc::Service, T, ()>;
pub type Sample<T> = iceoryx2::sample::Sample<ipc::Service, T, ()>;
/// A loaned, written sample not yet sent.
pub type SampleMut<T> = iceoryx2::sample_mut::SampleMut<ipc::Service, T, ()>;
pub type Server<Req> = iceoryx2::port::server::Server<ipc::Service, Req, (), TextReply, ()>;
pub type Client<Req> = iceoryx2::port::client::Client<ipc::Service, Req, (), TextReply, ()>;
pub type PubSub<T> = publish_subscribe::PortFactory<ipc::Service, T, ()>;
pub type ReqRes<Req> = request_response::PortFactory<ipc::Service, Req, (), TextReply, ()>;

/// Why an IPC operation failed; one line, naming the instance or service.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum IpcError {
    #[error("instance name {0:?}: use 1 to 40 characters from A–Z, a–z, 0–9, '-' and '_'")]
    InstanceName(String),
    #[error("instance {instance}: cannot create the node: {reason}")]
    Node { instance: String, reason: String },
    #[error("instance {instance}: service {service}: {reason}")]
    Service {
        instance: String,
        service: &'static str,
        reason: String,
    },
    #[error("instance {instance}: {what}: {reason}")]
    Port {
        instance: String,
        what: String,
        reason: String,
    },
    #[error(
        "instance {instance:?}: permission denied on {path}: its shared memory belongs to another user (run as that user)"
    )]
    PermissionDenied { instance: String, path: String },
    #[error("instance {instance:?} has no running {peer} (start it, or pass --instance)")]
    NotRunning {
        instance: String,
        peer: &'static str,
    },
    #[error("instance {instance}: no reply from {peer} within {timeout_ms} ms")]
    Timeout {
        instance: String,
        peer: &'static str,
        timeout_ms: u64,
    },
}

/// One fbc system: a name, and the iceoryx2 configuration whose prefix keeps its shared memory apart from every
/// other instance's.
#[derive(Debug, Clone)]
pub struct Instance {
    name: String,
    config: Config,
}

impl Instance {
    /// The instance `name`; its files in `/dev/shm` and `/tmp/iceoryx2` start with `fbc_<name>_`.
    pub fn new(name: &str) -> Result<Instance, IpcError> {
        let valid = (1..=40).contains(&name.len())
            && name
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_');
        if !valid {
            return Err(IpcError::InstanceName(name.to_string()));
        }
        let mut config = Config::default();
        config.global.prefix = FileName::new(Self::prefix_of(name).as_bytes())
            .map_err(|_| IpcError::InstanceName(name.to_string()))?;
        Ok(Instance {
            name: name.to_string(),
            config,
        })
    }

    fn prefix_of(name: &str) -> String {
        format!("fbc_{name}_")
    }

    /// The instance's name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The iceoryx2 configuration of the instance.
    pub fn config(&self) -> &Config {
        &self.config
    }

    /// A node of this instance. Signal handling stays with the process (the binaries turn SIGINT/SIGTERM into an
    /// orderly stop), and creating it removes what dead nodes of the instance left behind.
    pub fn node(&self, name: &str) -> Result<Node<ipc::Service>, IpcError> {
        self.node_of::<ipc::Service>(name)
    }

    /// A node of this instance for the state's wake-up ([`crate::wake`]), as [`Instance::node`] makes one.
    pub fn wake_node(&self, name: &str) -> Result<Node<wake::Service>, IpcError> {
        self.node_of::<wake::Service>(name)
    }

    fn node_of<S: iceoryx2::service::Service>(&self, name: &str) -> Result<Node<S>, IpcError> {
        let err = |reason: String| IpcError::Node {
            instance: self.name.clone(),
            reason,
        };
        let node_name = NodeName::new(name).map_err(|e| err(format!("{e:?}")))?;
        let node = NodeBuilder::new()
            .name(&node_name)
            .config(&self.config)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<S>()
            .map_err(|e| self.access_error().unwrap_or_else(|| err(format!("{e:?}"))))?;
        self.remove_dead_nodes();
        self.restrict_permissions();
        Ok(node)
    }

    /// Takes group and other permissions off the instance's files. iceoryx2 creates its resources for the owner
    /// only (0600), except the one management segment it keeps per prefix in `/dev/shm`, which it creates 0666:
    /// with it another user could not read the robot's state, but could corrupt the instance's bookkeeping.
    /// Processes of an instance all run as its owner, so nothing of it needs to be shared wider.
    fn restrict_permissions(&self) {
        use std::os::unix::fs::{MetadataExt, PermissionsExt};
        // SAFETY: geteuid has no preconditions.
        let me = unsafe { libc::geteuid() };
        for path in self.leftover_files() {
            let Ok(meta) = std::fs::symlink_metadata(&path) else {
                continue;
            };
            let mode = meta.permissions().mode();
            if meta.is_file() && meta.uid() == me && mode & 0o077 != 0 {
                let _ =
                    std::fs::set_permissions(&path, std::fs::Permissions::from_mode(mode & 0o700));
            }
        }
    }

    /// Removes the resources of nodes of this instance whose process died; returns how many were removed.
    pub fn remove_dead_nodes(&self) -> usize {
        self.remove_dead_nodes_of::<ipc::Service>() + self.remove_dead_nodes_of::<wake::Service>()
    }

    fn remove_dead_nodes_of<S: iceoryx2::service::Service>(&self) -> usize {
        let mut dead = Vec::new();
        let _ = Node::<S>::list(&self.config, |state| {
            if let NodeState::Dead(view) = state {
                dead.push(view);
            }
            CallbackProgression::Continue
        });
        dead.into_iter()
            .filter(|view| view.clone().try_remove_stale_resources().is_ok())
            .count()
    }

    /// Names of the live nodes of this instance (`hal-sim`, `rt-core`, `supervisor`, …).
    pub fn live_nodes(&self) -> Vec<String> {
        self.live_node_processes()
            .into_iter()
            .map(|(name, _)| name)
            .collect()
    }

    /// The live nodes of this instance with the process id of each (where iceoryx2 knows it).
    pub fn live_node_processes(&self) -> Vec<(String, Option<i32>)> {
        let mut out = Vec::new();
        let _ = Node::<ipc::Service>::list(&self.config, |state| {
            if let NodeState::Alive(view) = state {
                let name = view
                    .details()
                    .as_ref()
                    .map(|d| d.name().to_string())
                    .unwrap_or_default();
                let pid = view.id().pid::<ipc::Service>().ok().map(|p| p.value());
                out.push((name, pid));
            }
            CallbackProgression::Continue
        });
        out
    }

    /// A node for a command-line client of `peer` (the node name of the process it talks to). Refuses, creating
    /// nothing in shared memory, when no live `peer` runs in this instance.
    pub fn client_node(
        &self,
        name: &str,
        peer: &'static str,
    ) -> Result<Node<ipc::Service>, IpcError> {
        if !self.live_nodes().iter().any(|n| n == peer) {
            return Err(self.access_error().unwrap_or(IpcError::NotRunning {
                instance: self.name.clone(),
                peer,
            }));
        }
        self.node(name)
    }

    /// Why this process cannot see the instance's processes at all, if that is so: iceoryx2's node folder
    /// (owner-only) is not readable by this user. A peer that "does not run" for that reason is reported as such.
    pub fn access_error(&self) -> Option<IpcError> {
        let nodes = PathBuf::from(self.config.global.root_path().to_string()).join("nodes");
        match std::fs::read_dir(&nodes) {
            Err(e) if e.kind() == std::io::ErrorKind::PermissionDenied => {
                Some(IpcError::PermissionDenied {
                    instance: self.name.clone(),
                    path: nodes.display().to_string(),
                })
            }
            _ => None,
        }
    }

    /// Removes the instance's last shared-memory segment (iceoryx2 keeps one management segment per prefix by
    /// design). Only call it when no process of the instance runs any more.
    pub fn remove_management_segment(&self) {
        // SAFETY: the caller guarantees no process of this instance (prefix) is running.
        let _ =
            unsafe { iceoryx2::testing::remove_global_mgmt_segment::<ipc::Service>(&self.config) };
    }

    /// For a process of this instance that is leaving, its node closed: removes dead nodes' files and, if no node
    /// of the instance is alive any more, the management segment iceoryx2 keeps per prefix in `/dev/shm`. So a
    /// system whose processes were started by hand leaves nothing behind when the last one stops, as one started
    /// by `rt-launch` does. A process of the instance that starts in the instant between the check and the
    /// removal would find the segment gone; the processes start and stop far apart for that to matter.
    pub fn leave(&self) {
        self.remove_dead_nodes();
        if self.live_nodes().is_empty() {
            self.remove_management_segment();
        }
    }

    /// Files of this instance still present in `/dev/shm` and iceoryx2's root folder.
    pub fn leftover_files(&self) -> Vec<PathBuf> {
        let prefix = Self::prefix_of(&self.name);
        let root = PathBuf::from(self.config.global.root_path().to_string());
        let mut out = Vec::new();
        for dir in [
            PathBuf::from("/dev/shm"),
            root.clone(),
            root.join("services"),
            root.join("nodes"),
        ] {
            if let Ok(entries) = std::fs::read_dir(&dir) {
                for e in entries.flatten() {
                    if e.file_name().to_string_lossy().starts_with(&prefix) {
                        out.push(e.path());
                    }
                }
            }
        }
        out
    }

    fn service_error(&self, service: &'static str, reason: impl std::fmt::Debug) -> IpcError {
        IpcError::Service {
            instance: self.name.clone(),
            service,
            reason: format!("{reason:?}"),
        }
    }

    /// A port-creation error naming `what`.
    pub fn port_error(&self, what: &str, reason: impl std::fmt::Debug) -> IpcError {
        IpcError::Port {
            instance: self.name.clone(),
            what: what.to_string(),
            reason: format!("{reason:?}"),
        }
    }

    fn latest<T: std::fmt::Debug + ZeroCopySend + 'static>(
        &self,
        node: &Node<ipc::Service>,
        service: &'static str,
        buffer: usize,
    ) -> Result<PubSub<T>, IpcError> {
        let name: ServiceName = service
            .try_into()
            .map_err(|e| self.service_error(service, e))?;
        node.service_builder(&name)
            .publish_subscribe::<T>()
            .max_publishers(2)
            .max_subscribers(6)
            .max_nodes(16)
            .history_size(1)
            .subscriber_max_buffer_size(buffer)
            .subscriber_max_borrowed_samples(2)
            .enable_safe_overflow(true)
            .open_or_create()
            .map_err(|e| self.service_error(service, e))
    }

    /// `fbc/motor_state`.
    pub fn motor_state<const M: usize>(
        &self,
        node: &Node<ipc::Service>,
    ) -> Result<PubSub<MotorState<M>>, IpcError> {
        self.latest(node, "fbc/motor_state", 1)
    }

    /// `fbc/torque`.
    pub fn torque<const M: usize>(
        &self,
        node: &Node<ipc::Service>,
    ) -> Result<PubSub<TorqueCommand<M>>, IpcError> {
        self.latest(node, "fbc/torque", 1)
    }

    /// `fbc/plan`.
    pub fn plan<const M: usize>(
        &self,
        node: &Node<ipc::Service>,
    ) -> Result<PubSub<Plan<M>>, IpcError> {
        self.latest(node, "fbc/plan", 1)
    }

    /// `fbc/telemetry`.
    pub fn telemetry<const M: usize>(
        &self,
        node: &Node<ipc::Service>,
    ) -> Result<PubSub<Telemetry<M>>, IpcError> {
        self.latest(node, "fbc/telemetry", record_buffer::<Telemetry<M>>())
    }

    /// `hal/status`.
    pub fn hal_status<const M: usize>(
        &self,
        node: &Node<ipc::Service>,
    ) -> Result<PubSub<HalStatus<M>>, IpcError> {
        self.latest(node, "hal/status", record_buffer::<HalStatus<M>>())
    }

    /// `fbc/lockstep_word`: the supervisor's word for each tick it acts at, in lockstep.
    pub fn lockstep_word(
        &self,
        node: &Node<ipc::Service>,
    ) -> Result<PubSub<LockstepWord>, IpcError> {
        self.latest(node, "fbc/lockstep_word", 1)
    }

    /// `fbc/recorder_mark`: how far the launcher's recorder has read, in lockstep.
    pub fn recorder_mark(
        &self,
        node: &Node<ipc::Service>,
    ) -> Result<PubSub<RecorderMark>, IpcError> {
        self.latest(node, "fbc/recorder_mark", 1)
    }

    /// `fbc/motor_state_wake`: hal-sim notifies after each state, for `rt-core --wait event`; rt-core's
    /// plan-intake thread notifies when no state came for a millisecond ([`crate::wake`]).
    pub fn state_wake(
        &self,
        node: &Node<wake::Service>,
    ) -> Result<event::PortFactory<wake::Service>, IpcError> {
        self.event(node, "fbc/motor_state_wake", 4, 2)
    }

    /// `fbc/plan_event`: the supervisor notifies after each plan it publishes, so that rt-core's plan-intake thread
    /// sleeps until there is one instead of polling.
    pub fn plan_event(
        &self,
        node: &Node<ipc::Service>,
    ) -> Result<event::PortFactory<ipc::Service>, IpcError> {
        self.event(node, "fbc/plan_event", 4, 2)
    }

    fn event<S: iceoryx2::service::Service>(
        &self,
        node: &Node<S>,
        service: &'static str,
        notifiers: usize,
        listeners: usize,
    ) -> Result<event::PortFactory<S>, IpcError> {
        let name: ServiceName = service
            .try_into()
            .map_err(|e| self.service_error(service, e))?;
        node.service_builder(&name)
            .event()
            .max_notifiers(notifiers)
            .max_listeners(listeners)
            .open_or_create()
            .map_err(|e| self.service_error(service, e))
    }

    fn control<Req: std::fmt::Debug + ZeroCopySend + 'static>(
        &self,
        node: &Node<ipc::Service>,
        service: &'static str,
    ) -> Result<ReqRes<Req>, IpcError> {
        let name: ServiceName = service
            .try_into()
            .map_err(|e| self.service_error(service, e))?;
        node.service_builder(&name)
            .request_response::<Req, TextReply>()
            .max_servers(1)
            .max_clients(8)
            .max_nodes(16)
            .max_active_requests_per_client(2)
            .max_response_buffer_size(1)
            .enable_fire_and_forget_requests(false)
            .open_or_create()
            .map_err(|e| self.service_error(service, e))
    }

    /// `hal/control`.
    pub fn hal_control(&self, node: &Node<ipc::Service>) -> Result<ReqRes<HalRequest>, IpcError> {
        self.control(node, "hal/control")
    }

    /// `supervisor/cli`.
    pub fn supervisor_cli(
        &self,
        node: &Node<ipc::Service>,
    ) -> Result<ReqRes<CliRequest>, IpcError> {
        self.control(node, "supervisor/cli")
    }
}

/// Sends `request` through a fresh client of `factory` and waits up to `timeout` for the reply. For the CLIs and
/// the launcher, never the hard loop.
pub fn call<Req: std::fmt::Debug + ZeroCopySend + Copy + 'static>(
    instance: &Instance,
    factory: &ReqRes<Req>,
    peer: &'static str,
    request: Req,
    timeout: std::time::Duration,
) -> Result<TextReply, IpcError> {
    let client = factory
        .client_builder()
        .create()
        .map_err(|e| instance.port_error("control client", e))?;
    call_on(instance, &client, peer, request, timeout)
}

/// Like [`call`], through an existing client (which a caller that sends many requests keeps).
pub fn call_on<Req: std::fmt::Debug + ZeroCopySend + Copy + 'static>(
    instance: &Instance,
    client: &Client<Req>,
    peer: &'static str,
    request: Req,
    timeout: std::time::Duration,
) -> Result<TextReply, IpcError> {
    let started = std::time::Instant::now();
    // A server that has not connected yet would never see the request: wait for it first.
    let pending = loop {
        let pending = client
            .send_copy(request)
            .map_err(|e| instance.port_error("control request", e))?;
        if pending.number_of_server_connections() > 0 {
            break pending;
        }
        if started.elapsed() > timeout {
            return Err(IpcError::NotRunning {
                instance: instance.name().to_string(),
                peer,
            });
        }
        // A request sent before the connection exists reaches no server, so sending it again duplicates nothing.
        std::thread::sleep(std::time::Duration::from_micros(200));
    };
    loop {
        if let Some(reply) = pending
            .receive()
            .map_err(|e| instance.port_error("control reply", e))?
        {
            return Ok(*reply);
        }
        if started.elapsed() > timeout {
            return Err(IpcError::Timeout {
                instance: instance.name().to_string(),
                peer,
                timeout_ms: timeout.as_millis() as u64,
            });
        }
        std::thread::sleep(std::time::Duration::from_micros(200));
    }
}

#[cfg(test)]
mod record_buffer_tests {
    use super::*;

    #[test]
    fn a_recorder_buffers_2_mib_of_records_within_its_bounds() {
        // a third of a second of the bilateral system's telemetry at 10 kHz, half a second of its statuses
        assert!(record_buffer::<HalStatus<6>>() > 4_900);
        assert!(record_buffer::<Telemetry<6>>() > 3_400);
        let at_18 = record_buffer::<HalStatus<18>>();
        assert_eq!(
            at_18,
            RECORD_BUFFER_BYTES / std::mem::size_of::<HalStatus<18>>()
        );
        assert!((RECORD_BUFFER..RECORD_BUFFER_MAX).contains(&at_18));
        assert_eq!(record_buffer::<HalStatus<72>>(), RECORD_BUFFER);
        assert_eq!(record_buffer::<HalStatus<288>>(), RECORD_BUFFER);
        assert_eq!(record_buffer::<Telemetry<288>>(), RECORD_BUFFER);
        assert_eq!(record_buffer::<()>(), RECORD_BUFFER_MAX);
        assert_eq!(record_buffer::<[u8; 64]>(), RECORD_BUFFER_MAX);
    }
}
