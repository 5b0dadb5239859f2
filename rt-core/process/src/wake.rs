//! The state's wake-up: an iceoryx2 service type of its own for the one event on the hard loop's path.
//!
//! iceoryx2's `ipc::Service` signals events over a Unix datagram socket. A listener's wait there sets the socket
//! blocking (two `fcntl`), sets its timeout (`setsockopt`) and blocks in `recvfrom`; once woken it sets the socket
//! non-blocking again (two `fcntl`) and drains it with one more `recvfrom`. On the 2-vCPU KVM machines that took
//! 9.7 µs at the median from hal-sim's stamp to rt-core awake with the state (48 arms: 12.4), of a response of
//! about 10 µs at 3 arms. A futex handoff between the same two priorities on the same CPU takes 3.3 µs, and a
//! futex wait with a timeout 10–12 µs: the timer is what costs on this VM (docs/timing.md, "The state's
//! wake-up").
//!
//! [`Service`] is `ipc::Service` with iceoryx2's semaphore event (a process-shared semaphore in shared memory,
//! a futex underneath) in place of the socket. rt-core waits on it without a timeout, and its plan-intake thread,
//! which wakes at least once a millisecond anyway, wakes the loop when no state has come for a millisecond, so
//! that the loop still sees a silent hal-sim and its stop flag.

use core::fmt::Debug;
use iceoryx2_bb_elementary_traits::testing::abandonable::Abandonable;
use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend;
use iceoryx2_cal::shm_allocator::bump_allocator::BumpAllocator;
use iceoryx2_cal::shm_allocator::pool_allocator::PoolAllocator;
use iceoryx2_cal::*;

/// `ipc::Service` with a semaphore event.
#[derive(Debug, Clone)]
pub struct Service {}

impl iceoryx2::service::Service for Service {
    type StaticStorage = static_storage::recommended::Ipc;
    type ConfigSerializer = serialize::recommended::Recommended;
    type PersistentDynamicStorage<T: Debug + Send + Sync + ZeroCopySend + 'static> =
        dynamic_storage::recommended::PersistentIpc<T>;
    type Bag = bag::recommended::Recommended;
    type DynamicStorage<T: Debug + Send + Sync + ZeroCopySend + 'static> =
        dynamic_storage::recommended::Ipc<T>;
    type ServiceNameHasher = hash::recommended::Recommended;
    type SharedMemory = shared_memory::recommended::Ipc<PoolAllocator>;
    type ResizableSharedMemory = resizable_shared_memory::recommended::Ipc<PoolAllocator>;
    type Connection = zero_copy_connection::recommended::Ipc;
    type Event = event::SemaphoreShmCountingBitSet;
    type Monitoring = monitoring::recommended::Ipc;
    type Reactor = reactor::recommended::Ipc;
    type ArcThreadSafetyPolicy<T: Send + Debug + Abandonable> =
        arc_sync_policy::single_threaded::SingleThreaded<T>;
    type BlackboardMgmt<KeyType: Send + Sync + Debug + ZeroCopySend + 'static> =
        dynamic_storage::recommended::Ipc<KeyType>;
    type BlackboardPayload = shared_memory::recommended::Ipc<BumpAllocator>;
    type UniqueId = iceoryx2::unique_id_generator::unique_system_id::UniqueSystemId;
}

impl iceoryx2::service::internal::ServiceInternal<Service> for Service {}
