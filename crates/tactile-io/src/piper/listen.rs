//! [`BusListener`]: a passive reader of a Piper bus in leader/follower teleoperation. The
//! leader arm sends joint and gripper commands (0x155-0x157, 0x159) to the follower; the
//! follower reports its joints (0x2A5-0x2A8). The listener sends nothing: it decodes both into
//! the leader's targets (the recorded actions) and the follower's joints (the recorded state).

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use super::bus::CanBus;
use super::protocol::{Command, Feedback};

/// What the listener has seen.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Teleop {
    /// The leader's last targets: J1..J6 (rad), gripper (m).
    pub leader: [f64; 7],
    /// The follower's last joints and gripper.
    pub follower: [f64; 7],
    /// When a complete set of leader targets (three joint frames) last arrived.
    pub leader_at: Option<Instant>,
    /// When a complete set of follower joints last arrived.
    pub follower_at: Option<Instant>,
    /// Frames decoded / malformed.
    pub frames: [u64; 2],
}

/// The running listener; stops when dropped.
pub struct BusListener {
    state: Arc<Mutex<Teleop>>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl BusListener {
    /// Starts reading `bus`.
    pub fn spawn(mut bus: impl CanBus + 'static) -> Self {
        let state = Arc::new(Mutex::new(Teleop::default()));
        let stop = Arc::new(AtomicBool::new(false));
        let (s, st) = (state.clone(), stop.clone());
        let thread = std::thread::spawn(move || {
            let (mut lead, mut follow) = ([false; 3], [false; 3]);
            while !st.load(Ordering::SeqCst) {
                let frame = match bus.recv(Duration::from_millis(10)) {
                    Ok(Some(f)) => f,
                    Ok(None) => continue,
                    Err(_) => return,
                };
                let mut t = crate::lock(&s);
                let now = Instant::now();
                match (Command::decode(&frame), Feedback::decode(&frame)) {
                    (Ok(Command::JointTargets { first, angles }), _) => {
                        let i = usize::from(first) - 1;
                        t.leader[i] = angles[0].si();
                        t.leader[i + 1] = angles[1].si();
                        lead[i / 2] = true;
                        if lead.iter().all(|x| *x) {
                            t.leader_at = Some(now);
                            lead = [false; 3];
                        }
                        t.frames[0] += 1;
                    }
                    (Ok(Command::Gripper { stroke, .. }), _) => {
                        t.leader[6] = stroke.si();
                        t.frames[0] += 1;
                    }
                    (_, Ok(Some(Feedback::Joints { first, angles }))) => {
                        let i = usize::from(first) - 1;
                        t.follower[i] = angles[0].si();
                        t.follower[i + 1] = angles[1].si();
                        follow[i / 2] = true;
                        if follow.iter().all(|x| *x) {
                            t.follower_at = Some(now);
                            follow = [false; 3];
                        }
                        t.frames[0] += 1;
                    }
                    (_, Ok(Some(Feedback::Gripper { stroke, .. }))) => {
                        t.follower[6] = stroke.si();
                        t.frames[0] += 1;
                    }
                    (Ok(_), _) | (_, Ok(_)) => t.frames[0] += 1,
                    (Err(_), Err(_)) => t.frames[1] += 1,
                }
            }
        });
        Self { state, stop, thread: Some(thread) }
    }

    /// A snapshot.
    pub fn teleop(&self) -> Teleop {
        crate::lock(&self.state).clone()
    }
}

impl Drop for BusListener {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}
