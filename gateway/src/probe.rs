//! Bare Zenoh between two sites' sessions, with the sites' own configs (TLS, user and
//! password, access rules): the reference the gateway's bench compares itself with. The
//! on-board session publishes on one key, the off-board session subscribes to it; no
//! iceoryx2, no envelope, no gateway loop.

use crate::config::SiteConfig;
use crate::run::open_session;
use anyhow::{Result, anyhow, bail};
use std::time::{Duration, Instant};
use zenoh::Wait;
use zenoh::handlers::FifoChannelHandler;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::{CongestionControl, Priority};
use zenoh::sample::Sample;

/// A one-way bare Zenoh link: on-board publisher, off-board subscriber.
pub struct BareLink {
    publisher: Publisher<'static>,
    subscriber: Subscriber<FifoChannelHandler<Sample>>,
    _sessions: (zenoh::Session, zenoh::Session),
}

impl BareLink {
    /// Opens both sessions, declares the publisher (the gateway's QoS for state: express,
    /// data-high priority, drop) and the subscriber on `robuter/<robot>/bench/<name>`, and
    /// waits until a sample gets through.
    pub fn open(on: &SiteConfig, off: &SiteConfig, name: &str) -> Result<Self> {
        let key = format!("robuter/{}/bench/{name}", on.robot);
        let son = open_session(on)?;
        let soff = open_session(off)?;
        let publisher = son
            .declare_publisher(key.clone())
            .congestion_control(CongestionControl::Drop)
            .priority(Priority::DataHigh)
            .express(true)
            .wait()
            .map_err(|e| anyhow!("publisher on {key}: {e}"))?;
        let subscriber = soff
            .declare_subscriber(key.clone())
            .with(zenoh::handlers::FifoChannel::new(1024))
            .wait()
            .map_err(|e| anyhow!("subscriber on {key}: {e}"))?;
        let link = Self {
            publisher,
            subscriber,
            _sessions: (son, soff),
        };
        let start = Instant::now();
        loop {
            link.send(&[0u8; 8])?;
            if link.recv_timeout(Duration::from_millis(50)).is_some() {
                break;
            }
            if start.elapsed() > Duration::from_secs(15) {
                bail!("bare Zenoh: nothing got through {key} in 15 s");
            }
        }
        while link.try_recv().is_some() {}
        Ok(link)
    }

    /// Puts one payload.
    pub fn send(&self, bytes: &[u8]) -> Result<()> {
        self.publisher
            .put(bytes.to_vec())
            .wait()
            .map_err(|e| anyhow!("put: {e}"))
    }

    /// A received payload, if one is waiting.
    pub fn try_recv(&self) -> Option<Vec<u8>> {
        match self.subscriber.try_recv() {
            Ok(Some(s)) => Some(s.payload().to_bytes().into_owned()),
            _ => None,
        }
    }

    /// A received payload, blocking up to `d`.
    pub fn recv_timeout(&self, d: Duration) -> Option<Vec<u8>> {
        match self.subscriber.recv_timeout(d) {
            Ok(Some(s)) => Some(s.payload().to_bytes().into_owned()),
            _ => None,
        }
    }
}
