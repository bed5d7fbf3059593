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
use super::protocol::{self, KEY_PREFIX, Stream};
use super::station::{Action, QueryId, StationConfig, StationEvent, StationState};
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
        at: Instant,
    },
    UnknownKey(String),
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

fn deliver(tx: &SyncSender<Inbound>, drops: &DropCounts, item: Inbound) {
    match tx.try_send(item) {
        Ok(()) | Err(TrySendError::Disconnected(_)) => {}
        Err(TrySendError::Full(Inbound::Message { raw, .. })) => {
            *lock(drops).entry(raw.robot).or_default() += 1;
        }
        Err(TrySendError::Full(Inbound::UnknownKey(_))) => {}
    }
}

fn inbound(key: &str, kind: RawKind, payload: Vec<u8>, query: Option<QueryId>) -> Inbound {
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
        let robot_chunk = config.robot.clone().unwrap_or_else(|| "*".into());

        let mut subscribers = Vec::new();
        let data_key = format!("{KEY_PREFIX}/{robot_chunk}/**");
        let (t, d) = (tx.clone(), drops.clone());
        subscribers.push(
            session
                .declare_subscriber(data_key.clone())
                .callback(move |sample| {
                    let payload = sample.payload().to_bytes().into_owned();
                    deliver(
                        &t,
                        &d,
                        inbound(sample.key_expr().as_str(), RawKind::Sample, payload, None),
                    );
                })
                .wait()
                .map_err(|e| LinkError::zenoh(format!("subscribe to {data_key}"), e))?,
        );
        let alive_key = protocol::key(&robot_chunk, Stream::Alive);
        let (t, d) = (tx.clone(), drops.clone());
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
                        inbound(sample.key_expr().as_str(), kind, Vec::new(), None),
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
    stop: Arc<AtomicBool>,
    listeners: Listeners<StationEvent>,
    taps: Listeners<RawMessage>,
}

const TICK: Duration = Duration::from_millis(100);
const QUERY_TIMEOUT: Duration = Duration::from_secs(5);

impl Worker {
    fn run(self) {
        let mut last_tick = Instant::now();
        while !self.stop.load(Ordering::SeqCst) {
            let first = match self.rx.recv_timeout(TICK) {
                Ok(m) => Some(m),
                Err(mpsc::RecvTimeoutError::Timeout) => None,
                Err(mpsc::RecvTimeoutError::Disconnected) => break,
            };
            let mut actions = Vec::new();
            let mut events = Vec::new();
            {
                let mut st = lock(&self.state);
                for m in first
                    .into_iter()
                    .chain(std::iter::from_fn(|| self.rx.try_recv().ok()).take(256))
                {
                    actions.extend(self.handle(&mut st, m));
                }
                let now = Instant::now();
                for (robot, n) in std::mem::take(&mut *lock(&self.drops)) {
                    for _ in 0..n {
                        st.on_overload_drop(&robot, now);
                    }
                }
                if now.saturating_duration_since(last_tick) >= TICK {
                    last_tick = now;
                    actions.extend(st.tick(now));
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

    fn handle(&self, st: &mut StationState, m: Inbound) -> Vec<Action> {
        match m {
            Inbound::UnknownKey(k) => {
                st.on_unknown_key(&k);
                Vec::new()
            }
            Inbound::Message { raw, query, at } => {
                if !lock(&self.taps).is_empty() {
                    broadcast(&self.taps, &raw);
                }
                match (raw.kind, query) {
                    (RawKind::PresenceUp, _) => st.on_presence(&raw.robot, true, at),
                    (RawKind::PresenceDown, _) => st.on_presence(&raw.robot, false, at),
                    (RawKind::Reply, Some(q)) => {
                        st.on_reply(&raw.robot, raw.stream, q, &raw.payload, at)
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
        let (tx, drops) = (self.tx.clone(), self.drops.clone());
        let result = self
            .session
            .get(key.clone())
            .timeout(QUERY_TIMEOUT)
            .callback({
                let key = key.clone();
                move |reply| match reply.result() {
                    Ok(sample) => {
                        // Attributed by the key we asked on, whatever key the replier used.
                        let payload = sample.payload().to_bytes().into_owned();
                        deliver(
                            &tx,
                            &drops,
                            inbound(&key, RawKind::Reply, payload, Some(query)),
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
            })
            .wait();
        if let Err(e) = result {
            tracing::warn!("cannot query {key}: {e}");
        }
    }
}
