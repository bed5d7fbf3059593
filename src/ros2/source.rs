//! The `ros2` source: Zenoh subscriptions for one ROS 2 robot feeding a shared [`Ros2Robot`].
//!
//! Zenoh callbacks only copy the payload into a bounded channel (never block Zenoh's threads); one
//! worker thread decodes and applies, holding the state's mutex only while it does, and ticks the
//! state every 50 ms so scans waiting for their transform are placed on time. Latched topics (`/map`,
//! `/tf_static`) are subscribed with zenoh-ext's advanced subscriber and its history, exactly as
//! rmw_zenoh subscribes transient-local topics, so a station that joins late still gets the last map
//! from the publisher's cache. Behind zenoh-bridge-ros2dds, the bridge's publication caches are
//! queried instead (`@ros2_pub_cache/*/<topic>`).

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, TrySendError};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use zenoh::Wait;
use zenoh::query::ReplyKeyExpr;
use zenoh::sample::SampleKind;
use zenoh_ext::{AdvancedSubscriberBuilderExt, HistoryConfig};

use super::Ros2Error;
use super::keys::{EntityKind, KeyFormat, NodeIdentity, TokenQos};
use super::state::{Role, Ros2Robot};

/// Messages the callbacks may queue before new ones are dropped (and counted).
pub const QUEUE_CAPACITY: usize = 4096;

/// One message as received, for recorders.
#[derive(Clone, Debug)]
pub struct RawRos2 {
    /// Which topic role.
    pub role: Role,
    /// Full ROS topic name.
    pub topic: String,
    /// ROS type name.
    pub ros_type: &'static str,
    /// CDR payload with its encapsulation header.
    pub payload: Vec<u8>,
    /// Receive time, ns since the Unix epoch.
    pub received_ns: u64,
    /// Publication time from the rmw_zenoh attachment, if any.
    pub published_ns: Option<u64>,
}

/// Called by the worker for every message, before it is applied (e.g. an MCAP recorder).
pub type RawSink = Box<dyn FnMut(&RawRos2) + Send>;

enum Input {
    Sample {
        role: Role,
        payload: Vec<u8>,
        attachment: Option<Vec<u8>>,
        received_ns: u64,
    },
    Token {
        key: String,
        alive: bool,
    },
}

fn unix_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
}

/// Locks a state mutex; a panic elsewhere while holding it leaves plain data we can still read.
pub fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// A running ROS 2 source. Dropping it stops the worker and undeclares everything.
pub struct Ros2Source {
    state: Arc<Mutex<Ros2Robot>>,
    stop: Arc<AtomicBool>,
    dropped: Arc<AtomicU64>,
    worker: Option<JoinHandle<()>>,
    _subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
    _advanced: Vec<zenoh_ext::AdvancedSubscriber<()>>,
    _tokens: Vec<zenoh::liveliness::LivelinessToken>,
}

impl Ros2Source {
    /// Subscribes to the robot's topics and its liveliness on `session`.
    pub fn start(
        session: &zenoh::Session,
        robot: Ros2Robot,
        mut sink: Option<RawSink>,
    ) -> Result<Self, Ros2Error> {
        let config = robot.config().clone();
        let naming = config.naming.clone();
        let topics: Vec<(Role, String)> = Role::ALL
            .iter()
            .map(|r| (*r, robot.topic(*r).to_string()))
            .collect();
        let state = Arc::new(Mutex::new(robot));
        let (tx, rx) = std::sync::mpsc::sync_channel::<Input>(QUEUE_CAPACITY);
        let dropped = Arc::new(AtomicU64::new(0));
        let send = {
            let dropped = dropped.clone();
            move |tx: &SyncSender<Input>, input: Input| match tx.try_send(input) {
                Ok(()) | Err(TrySendError::Disconnected(_)) => {}
                Err(TrySendError::Full(_)) => {
                    dropped.fetch_add(1, Ordering::Relaxed);
                }
            }
        };

        let mut subscribers = Vec::new();
        let mut advanced = Vec::new();
        for (role, topic) in &topics {
            let ty = role.known_type();
            let key = naming.data_key(topic, &ty, None);
            let callback = {
                let tx = tx.clone();
                let send = send.clone();
                let role = *role;
                move |sample: zenoh::sample::Sample| {
                    if sample.kind() != SampleKind::Put {
                        return;
                    }
                    send(
                        &tx,
                        Input::Sample {
                            role,
                            payload: sample.payload().to_bytes().into_owned(),
                            attachment: sample.attachment().map(|a| a.to_bytes().into_owned()),
                            received_ns: unix_ns(),
                        },
                    );
                }
            };
            let zerr = |e: zenoh::Error| Ros2Error::zenoh(format!("subscribe to {key}"), e);
            if role.is_latched() && naming.format == KeyFormat::RmwZenoh {
                let sub = session
                    .declare_subscriber(key.clone())
                    .history(
                        HistoryConfig::default()
                            .detect_late_publishers()
                            .max_samples(1),
                    )
                    .subscriber_detection()
                    .callback(callback)
                    .wait()
                    .map_err(zerr)?;
                advanced.push(sub);
            } else {
                let sub = session
                    .declare_subscriber(key.clone())
                    .callback(callback.clone())
                    .wait()
                    .map_err(zerr)?;
                subscribers.push(sub);
                if let (true, Some(sel)) = (role.is_latched(), naming.history_selector(topic)) {
                    // The bridge's publication caches answer with the topic's key; feed the replies
                    // like samples.
                    let cb = callback.clone();
                    session
                        .get(sel.clone())
                        .accept_replies(ReplyKeyExpr::Any)
                        .timeout(Duration::from_secs(5))
                        .callback(move |reply| {
                            if let Ok(s) = reply.result() {
                                cb(s.clone());
                            }
                        })
                        .wait()
                        .map_err(|e| Ros2Error::zenoh(format!("query {sel}"), e))?;
                }
            }
        }

        let liveliness_key = naming.liveliness_selector();
        let lv = {
            let tx = tx.clone();
            let send = send.clone();
            session
                .liveliness()
                .declare_subscriber(liveliness_key.clone())
                .history(true)
                .callback(move |sample| {
                    send(
                        &tx,
                        Input::Token {
                            key: sample.key_expr().as_str().to_string(),
                            alive: sample.kind() == SampleKind::Put,
                        },
                    );
                })
                .wait()
                .map_err(|e| Ros2Error::zenoh(format!("watch liveliness {liveliness_key}"), e))?
        };
        subscribers.push(lv);

        // Announce ourselves in the ROS graph so `ros2 node list` / `ros2 topic info` see the station.
        let mut tokens = Vec::new();
        if naming.format == KeyFormat::RmwZenoh {
            let me = NodeIdentity {
                domain: naming.domain,
                zid: session.zid().to_string(),
                namespace: "/".into(),
                name: station_node_name(&config.namespace),
            };
            let mut keys = vec![me.node_token()];
            for (k, (role, topic)) in topics.iter().enumerate() {
                let qos = TokenQos {
                    reliable: true,
                    transient_local: role.is_latched(),
                    depth: Some(if role.is_latched() { 1 } else { 10 }),
                };
                let id = u32::try_from(k + 1).unwrap_or(u32::MAX);
                keys.push(me.topic_token(
                    id,
                    EntityKind::Subscription,
                    topic,
                    &role.known_type(),
                    qos,
                ));
            }
            for k in keys {
                let t = session
                    .liveliness()
                    .declare_token(k.clone())
                    .wait()
                    .map_err(|e| Ros2Error::zenoh(format!("declare token {k}"), e))?;
                tokens.push(t);
            }
        }
        drop(tx);

        let stop = Arc::new(AtomicBool::new(false));
        let worker = {
            let state = state.clone();
            let stop = stop.clone();
            let topics = topics.clone();
            std::thread::Builder::new()
                .name("ros2-source".into())
                .spawn(move || worker(&rx, &state, &stop, &topics, &mut sink))
                .map_err(Ros2Error::Thread)?
        };
        Ok(Self {
            state,
            stop,
            dropped,
            worker: Some(worker),
            _subscribers: subscribers,
            _advanced: advanced,
            _tokens: tokens,
        })
    }

    /// The shared state (lock with [`lock`]).
    pub fn state(&self) -> &Arc<Mutex<Ros2Robot>> {
        &self.state
    }

    /// Messages dropped because the worker fell behind.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }

    /// Stops the worker (after it applied what was queued) and returns the final state.
    pub fn stop(mut self) -> Arc<Mutex<Ros2Robot>> {
        self.shutdown();
        self.state.clone()
    }

    fn shutdown(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(w) = self.worker.take()
            && w.join().is_err()
        {
            tracing::error!("the ROS 2 worker thread panicked");
        }
    }
}

impl Drop for Ros2Source {
    fn drop(&mut self) {
        self.shutdown();
    }
}

/// The station's node name in the ROS graph: `rescue_station` (+ `_<ns>` per robot, so two
/// sources on one session do not share a node name).
fn station_node_name(namespace: &str) -> String {
    let ns: String = namespace
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() { c } else { '_' })
        .collect();
    let ns = ns.trim_matches('_');
    if ns.is_empty() {
        "rescue_station".into()
    } else {
        format!("rescue_station_{ns}")
    }
}

fn apply(
    input: Input,
    state: &Mutex<Ros2Robot>,
    topics: &[(Role, String)],
    sink: &mut Option<RawSink>,
) {
    match input {
        Input::Sample {
            role,
            payload,
            attachment,
            received_ns,
        } => {
            if let Some(sink) = sink {
                let published_ns = attachment
                    .as_deref()
                    .and_then(super::keys::Attachment::parse)
                    .and_then(|a| u64::try_from(a.source_timestamp_ns).ok());
                let topic = topics
                    .iter()
                    .find(|(r, _)| *r == role)
                    .map(|(_, t)| t.clone())
                    .unwrap_or_default();
                sink(&RawRos2 {
                    role,
                    topic,
                    ros_type: role.known_type().ros_name,
                    payload: payload.clone(),
                    received_ns,
                    published_ns,
                });
            }
            let now = Instant::now();
            if role == Role::Camera {
                // Decode the picture without the lock: the GUI thread reads this state every frame.
                let due = lock(state).camera_due(now);
                let pixels = due.then(|| super::state::decode_camera(&payload));
                lock(state).on_camera_sample(&payload, attachment.as_deref(), now, pixels);
            } else {
                lock(state).on_sample(role, &payload, attachment.as_deref(), now);
            }
        }
        Input::Token { key, alive } => lock(state).on_token(&key, alive),
    }
}

fn worker(
    rx: &Receiver<Input>,
    state: &Mutex<Ros2Robot>,
    stop: &AtomicBool,
    topics: &[(Role, String)],
    sink: &mut Option<RawSink>,
) {
    let tick = Duration::from_millis(50);
    let mut last_tick = Instant::now();
    let mut rebuilds = crate::link::fallback::Rebuilder::<()>::start();
    loop {
        match rx.recv_timeout(tick) {
            Ok(input) => apply(input, state, topics, sink),
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => return,
        }
        let now = Instant::now();
        if now.duration_since(last_tick) >= tick {
            let mut st = lock(state);
            st.tick(now);
            // `graph` redraws run on the rebuild thread, off this lock.
            for ((), grid) in rebuilds.done() {
                st.install_rebuild(grid);
            }
            if let Some(job) = st.take_rebuild_job(now)
                && let Some(((), grid)) = rebuilds.submit((), job)
            {
                st.install_rebuild(grid);
            }
            last_tick = now;
        }
        if stop.load(Ordering::Relaxed) {
            // Apply whatever is already queued, then leave.
            while let Ok(input) = rx.try_recv() {
                apply(input, state, topics, sink);
            }
            return;
        }
    }
}
