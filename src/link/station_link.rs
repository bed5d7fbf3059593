//! The station's Zenoh session: subscribes to every robot's streams and presence, runs the
//! [`StationState`] rules on a worker thread, and executes the queries they ask for.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, Receiver, Sender, SyncSender, TrySendError};
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant, SystemTime};

use zenoh::Wait;
use zenoh::sample::SampleKind;

use super::LinkError;
use super::fallback::Rebuilder;
use super::protocol::{self, KEY_PREFIX, Stream};
use super::station::{
    Action, CAMERA_DECODE_PERIOD, CameraSample, LayerId, QueryId, StationConfig, StationEvent,
    StationState, decode_camera_sample,
};
use super::zenoh_cfg::{Endpoints, link_config};

/// How a station link is set up.
#[derive(Clone, Debug, Default)]
pub struct LinkConfig {
    /// Where to connect / listen.
    pub endpoints: Endpoints,
    /// Only this robot (`rescue/<id>/**`); `None` = every robot.
    pub robot: Option<String>,
    /// The state machine's numbers.
    pub station: StationConfig,
}

/// What kind of raw link message a tap sees.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RawKind {
    /// A publication.
    Sample,
    /// A reply to one of the station's queries.
    Reply,
    /// The liveliness token appeared (payload empty).
    PresenceUp,
    /// The liveliness token vanished (payload empty).
    PresenceDown,
}

/// One message as it came off the link, for recording.
#[derive(Clone, Debug)]
pub struct RawMessage {
    /// The key it arrived on.
    pub key: String,
    /// Robot id from the key.
    pub robot: String,
    /// Stream from the key.
    pub stream: Stream,
    /// Sample, reply or presence.
    pub kind: RawKind,
    /// The payload, undecoded.
    pub payload: Vec<u8>,
    /// Arrival time.
    pub received: SystemTime,
}

enum Inbound {
    Message {
        raw: RawMessage,
        query: Option<QueryId>,
        /// The Zenoh session that answered, for replies.
        replier: Option<String>,
        at: Instant,
    },
    UnknownKey(String),
    /// A query is over: every reply is in, or it timed out.
    QueryDone {
        robot: String,
        stream: Stream,
        query: QueryId,
    },
    /// A reply came on another key than the one asked.
    WrongKey {
        robot: String,
        asked: String,
        got: String,
    },
}

/// Payload bytes waiting in the inbox, per robot and in all, against the station's caps: a flood
/// of large messages is refused at the door instead of filling memory.
#[derive(Debug, Default)]
struct Queued {
    total: usize,
    per_robot: BTreeMap<String, usize>,
    refused: BTreeMap<String, u64>,
    max_per_robot: usize,
    max_total: usize,
}

impl Queued {
    /// Reserves room for `len` bytes of `robot`; false (and counted) when over a cap.
    fn reserve(&mut self, robot: &str, len: usize) -> bool {
        let mine = self.per_robot.get(robot).copied().unwrap_or(0);
        if mine.saturating_add(len) > self.max_per_robot
            || self.total.saturating_add(len) > self.max_total
        {
            let n = self.refused.entry(robot.to_string()).or_default();
            *n = n.saturating_add(1);
            return false;
        }
        self.total = self.total.saturating_add(len);
        *self.per_robot.entry(robot.to_string()).or_default() += len;
        true
    }

    fn release(&mut self, robot: &str, len: usize) {
        self.total = self.total.saturating_sub(len);
        if let Some(n) = self.per_robot.get_mut(robot) {
            *n = n.saturating_sub(len);
            if *n == 0 {
                self.per_robot.remove(robot);
            }
        }
    }
}

type QueueBudget = Arc<Mutex<Queued>>;

/// Sends [`Inbound::QueryDone`] when the query's reply callback is dropped (Zenoh drops it once
/// the query is over).
struct DoneGuard {
    tx: SyncSender<Inbound>,
    robot: String,
    stream: Stream,
    query: QueryId,
}

impl Drop for DoneGuard {
    fn drop(&mut self) {
        let _ = self.tx.try_send(Inbound::QueryDone {
            robot: std::mem::take(&mut self.robot),
            stream: self.stream,
            query: self.query,
        });
    }
}

const INBOX: usize = 4096;

type Listeners<T> = Arc<Mutex<Vec<Sender<T>>>>;

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

fn broadcast<T: Clone>(listeners: &Mutex<Vec<Sender<T>>>, item: &T) {
    lock(listeners).retain(|tx| tx.send(item.clone()).is_ok());
}

/// The station's link: a Zenoh session, subscribers and a worker thread.
pub struct StationLink {
    state: Arc<Mutex<StationState>>,
    session: zenoh::Session,
    stop: Arc<AtomicBool>,
    worker: Option<JoinHandle<()>>,
    listeners: Listeners<StationEvent>,
    taps: Listeners<RawMessage>,
    _subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
}

impl std::fmt::Debug for StationLink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("StationLink").finish_non_exhaustive()
    }
}

/// Drops on a full inbox are counted per robot here and handed to the state by the worker.
type DropCounts = Arc<Mutex<BTreeMap<String, u64>>>;

fn deliver(tx: &SyncSender<Inbound>, drops: &DropCounts, budget: &QueueBudget, item: Inbound) {
    let reserved = match &item {
        Inbound::Message { raw, .. } => {
            let len = raw.payload.len();
            if !lock(budget).reserve(&raw.robot, len) {
                return;
            }
            Some((raw.robot.clone(), len))
        }
        _ => None,
    };
    match tx.try_send(item) {
        Ok(()) => {}
        Err(TrySendError::Disconnected(_)) => {}
        Err(TrySendError::Full(Inbound::Message { raw, .. })) => {
            let mut d = lock(drops);
            let n = d.entry(raw.robot).or_default();
            *n = n.saturating_add(1);
            drop(d);
            if let Some((robot, len)) = reserved {
                lock(budget).release(&robot, len);
            }
        }
        Err(TrySendError::Full(_)) => {}
    }
}

fn inbound(
    key: &str,
    kind: RawKind,
    payload: Vec<u8>,
    query: Option<QueryId>,
    replier: Option<String>,
) -> Inbound {
    match protocol::parse_key(key) {
        Some((robot, stream)) => Inbound::Message {
            raw: RawMessage {
                key: key.to_string(),
                robot: robot.to_string(),
                stream,
                kind,
                payload,
                received: SystemTime::now(),
            },
            query,
            replier,
            at: Instant::now(),
        },
        None => Inbound::UnknownKey(key.to_string()),
    }
}

impl StationLink {
    /// Opens the session, subscribes and starts the worker.
    pub fn start(config: LinkConfig) -> Result<Self, LinkError> {
        if let Some(id) = &config.robot {
            protocol::validate_robot_id(id)?;
        }
        let (zconfig, _mission) = link_config(&config.endpoints)?;
        let session = zenoh::open(zconfig)
            .wait()
            .map_err(|e| LinkError::zenoh("open the session", e))?;
        let (tx, rx) = mpsc::sync_channel::<Inbound>(INBOX);
        let drops: DropCounts = Arc::default();
        let budget: QueueBudget = Arc::new(Mutex::new(Queued {
            max_per_robot: config.station.max_queued_bytes_per_robot,
            max_total: config.station.max_queued_bytes,
            ..Queued::default()
        }));
        let robot_chunk = config.robot.clone().unwrap_or_else(|| "*".into());

        let mut subscribers = Vec::new();
        let data_key = format!("{KEY_PREFIX}/{robot_chunk}/**");
        let (t, d, b) = (tx.clone(), drops.clone(), budget.clone());
        subscribers.push(
            session
                .declare_subscriber(data_key.clone())
                .callback(move |sample| {
                    let payload = sample.payload().to_bytes().into_owned();
                    deliver(
                        &t,
                        &d,
                        &b,
                        inbound(
                            sample.key_expr().as_str(),
                            RawKind::Sample,
                            payload,
                            None,
                            None,
                        ),
                    );
                })
                .wait()
                .map_err(|e| LinkError::zenoh(format!("subscribe to {data_key}"), e))?,
        );
        let alive_key = protocol::key(&robot_chunk, Stream::Alive);
        let (t, d, b) = (tx.clone(), drops.clone(), budget.clone());
        subscribers.push(
            session
                .liveliness()
                .declare_subscriber(alive_key.clone())
                .history(true)
                .callback(move |sample| {
                    let kind = match sample.kind() {
                        SampleKind::Put => RawKind::PresenceUp,
                        SampleKind::Delete => RawKind::PresenceDown,
                    };
                    deliver(
                        &t,
                        &d,
                        &b,
                        inbound(sample.key_expr().as_str(), kind, Vec::new(), None, None),
                    );
                })
                .wait()
                .map_err(|e| LinkError::zenoh(format!("subscribe to liveliness {alive_key}"), e))?,
        );

        let state = Arc::new(Mutex::new(StationState::new(config.station)));
        let stop = Arc::new(AtomicBool::new(false));
        let listeners: Listeners<StationEvent> = Arc::default();
        let taps: Listeners<RawMessage> = Arc::default();
        let worker = Worker {
            state: state.clone(),
            session: session.clone(),
            rx,
            tx,
            drops,
            budget,
            stop: stop.clone(),
            listeners: listeners.clone(),
            taps: taps.clone(),
        };
        let worker = std::thread::Builder::new()
            .name("station-link".into())
            .spawn(move || worker.run())
            .map_err(LinkError::Thread)?;
        Ok(Self {
            state,
            session,
            stop,
            worker: Some(worker),
            listeners,
            taps,
            _subscribers: subscribers,
        })
    }

    /// The shared station state (lock briefly: the worker needs it for every message).
    pub fn state(&self) -> Arc<Mutex<StationState>> {
        self.state.clone()
    }

    /// Locks the state.
    pub fn lock_state(&self) -> MutexGuard<'_, StationState> {
        lock(&self.state)
    }

    /// A receiver of every state change from now on (dropping it unsubscribes).
    pub fn subscribe(&self) -> Receiver<StationEvent> {
        let (tx, rx) = mpsc::channel();
        lock(&self.listeners).push(tx);
        rx
    }

    /// A receiver of every raw link message from now on, before it is applied (for recording).
    pub fn tap(&self) -> Receiver<RawMessage> {
        let (tx, rx) = mpsc::channel();
        lock(&self.taps).push(tx);
        rx
    }

    /// The Zenoh session, for layers that add their own declarations on the same link (ROS 2).
    pub fn session(&self) -> &zenoh::Session {
        &self.session
    }

    /// The endpoints this session listens on.
    pub fn locators(&self) -> Vec<String> {
        self.session
            .info()
            .locators()
            .wait()
            .iter()
            .map(ToString::to_string)
            .collect()
    }

    /// Stops the worker and closes the session.
    pub fn stop(mut self) {
        self.shutdown();
    }

    fn shutdown(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(w) = self.worker.take()
            && w.join().is_err()
        {
            tracing::error!("the station link worker panicked");
        }
        if let Err(e) = self.session.close().wait() {
            tracing::debug!("closing the station session: {e}");
        }
    }
}

impl Drop for StationLink {
    fn drop(&mut self) {
        self.shutdown();
    }
}

struct Worker {
    state: Arc<Mutex<StationState>>,
    session: zenoh::Session,
    rx: Receiver<Inbound>,
    tx: SyncSender<Inbound>,
    drops: DropCounts,
    budget: QueueBudget,
    stop: Arc<AtomicBool>,
    listeners: Listeners<StationEvent>,
    taps: Listeners<RawMessage>,
}

type CameraSampleResult = Result<CameraSample, protocol::ProtocolError>;

const TICK: Duration = Duration::from_millis(100);
const QUERY_TIMEOUT: Duration = Duration::from_secs(5);

impl Worker {
    fn run(self) {
        let mut last_tick = Instant::now();
        let mut camera_decoded: BTreeMap<String, Instant> = BTreeMap::new();
        let mut rebuilds = Rebuilder::<(String, LayerId)>::start();
        while !self.stop.load(Ordering::SeqCst) {
            let first = match self.rx.recv_timeout(TICK) {
                Ok(m) => Some(m),
                Err(mpsc::RecvTimeoutError::Timeout) => None,
                Err(mpsc::RecvTimeoutError::Disconnected) => break,
            };
            let batch: Vec<Inbound> = first
                .into_iter()
                .chain(std::iter::from_fn(|| self.rx.try_recv().ok()).take(256))
                .collect();
            // Camera pictures are decoded here, before the state's lock: a JPEG takes a few
            // milliseconds, and the GUI locks the state every frame.
            let batch: Vec<(Inbound, Option<CameraSampleResult>)> = batch
                .into_iter()
                .map(|m| {
                    let camera = match &m {
                        Inbound::Message { raw, at, .. }
                            if raw.stream == Stream::Camera && raw.kind == RawKind::Sample =>
                        {
                            let due = camera_decoded.get(&raw.robot).is_none_or(|t| {
                                at.saturating_duration_since(*t) >= CAMERA_DECODE_PERIOD
                            });
                            let sample = decode_camera_sample(&raw.payload, due);
                            if due && matches!(&sample, Ok(s) if matches!(s.pixels, Some(Ok(_)))) {
                                camera_decoded.insert(raw.robot.clone(), *at);
                            }
                            Some(sample)
                        }
                        _ => None,
                    };
                    (m, camera)
                })
                .collect();
            let mut actions = Vec::new();
            let mut events = Vec::new();
            {
                let mut st = lock(&self.state);
                for (m, camera) in batch {
                    actions.extend(self.handle(&mut st, m, camera));
                }
                let now = Instant::now();
                for (robot, n) in std::mem::take(&mut *lock(&self.drops)) {
                    for _ in 0..n.min(1_000) {
                        st.on_overload_drop(&robot, now);
                    }
                }
                for (robot, n) in std::mem::take(&mut lock(&self.budget).refused) {
                    st.on_queue_full(&robot, n, now);
                }
                if now.saturating_duration_since(last_tick) >= TICK {
                    last_tick = now;
                    actions.extend(st.tick(now));
                }
                // `graph` redraws: install those done, hand out those due.
                for ((robot, layer), grid) in rebuilds.done() {
                    st.install_rebuild(&robot, layer, grid, now);
                }
                for (robot, layer, job) in st.take_rebuild_jobs(now) {
                    if let Some(((robot, layer), grid)) = rebuilds.submit((robot, layer), job) {
                        st.install_rebuild(&robot, layer, grid, now);
                    }
                }
                events.extend(st.drain_events());
            }
            for a in actions {
                self.execute(a);
            }
            for e in &events {
                broadcast(&self.listeners, e);
            }
        }
    }

    fn handle(
        &self,
        st: &mut StationState,
        m: Inbound,
        camera: Option<CameraSampleResult>,
    ) -> Vec<Action> {
        match m {
            Inbound::UnknownKey(k) => {
                st.on_unknown_key(&k);
                Vec::new()
            }
            Inbound::QueryDone {
                robot,
                stream,
                query,
            } => st.on_query_done(&robot, stream, query, Instant::now()),
            Inbound::WrongKey { robot, asked, got } => {
                st.on_wrong_reply_key(&robot, &asked, &got, Instant::now());
                Vec::new()
            }
            Inbound::Message {
                raw,
                query,
                replier,
                at,
            } => {
                lock(&self.budget).release(&raw.robot, raw.payload.len());
                if !lock(&self.taps).is_empty() {
                    broadcast(&self.taps, &raw);
                }
                if let Some(sample) = camera {
                    return st.on_camera(&raw.robot, raw.payload.len(), sample, at);
                }
                match (raw.kind, query) {
                    (RawKind::PresenceUp, _) => st.on_presence(&raw.robot, true, at),
                    (RawKind::PresenceDown, _) => st.on_presence(&raw.robot, false, at),
                    (RawKind::Reply, Some(q)) => {
                        st.on_reply_from(&raw.robot, raw.stream, q, replier, &raw.payload, at)
                    }
                    _ => st.on_sample(&raw.robot, raw.stream, &raw.payload, at),
                }
            }
        }
    }

    fn execute(&self, action: Action) {
        let (robot, stream, query) = match action {
            Action::QuerySnapshot { robot, query } => (robot, Stream::MapSnapshot, query),
            Action::QueryPath { robot, query } => (robot, Stream::Path, query),
            Action::QueryInfo { robot, query } => (robot, Stream::Info, query),
        };
        let key = protocol::key(&robot, stream);
        let (tx, drops, budget) = (self.tx.clone(), self.drops.clone(), self.budget.clone());
        let done = DoneGuard {
            tx: self.tx.clone(),
            robot: robot.clone(),
            stream,
            query,
        };
        let mut get = self.session.get(key.clone()).timeout(QUERY_TIMEOUT);
        if stream == Stream::Info {
            // Every answer, unconsolidated: two sessions answering for one robot id are two
            // robots claiming it, which the station must see rather than flap between.
            get = get
                .target(zenoh::query::QueryTarget::All)
                .consolidation(zenoh::query::ConsolidationMode::None);
        }
        let result = get
            .callback({
                let key = key.clone();
                move |reply| {
                    let _done = &done;
                    match reply.result() {
                        Ok(sample) => {
                            // Only on the key asked: a peer answering with another robot's key
                            // does not get to speak for it.
                            if sample.key_expr().as_str() != key {
                                let _ = tx.try_send(Inbound::WrongKey {
                                    robot: robot.clone(),
                                    asked: key.clone(),
                                    got: sample.key_expr().as_str().chars().take(200).collect(),
                                });
                                return;
                            }
                            let payload = sample.payload().to_bytes().into_owned();
                            let replier = reply.replier_id().map(|id| id.zid().to_string());
                            deliver(
                                &tx,
                                &drops,
                                &budget,
                                inbound(&key, RawKind::Reply, payload, Some(query), replier),
                            );
                        }
                        Err(e) => {
                            tracing::debug!(
                                "query {query} on {robot}/{}: error reply {:?}",
                                stream.suffix(),
                                e.payload().to_bytes()
                            );
                        }
                    }
                }
            })
            .wait();
        if let Err(e) = result {
            tracing::warn!("cannot query {key}: {e}");
        }
    }
}
