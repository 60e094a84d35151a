//! Real round trips through iceoryx2 between nodes of one domain, in unique domains
//! so tests run in parallel; each test ends by checking the domain left no files.

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::Duration;

use iceoryx2::prelude::*;
use pushq_messages::*;
use pushq_world::Action;

/// Env var that turns `dead_node_helper` into the child process of `dead_node_is_cleaned_up`.
const CHILD_DOMAIN_ENV: &str = "PUSHQ_MESSAGES_TEST_CHILD_DOMAIN";

fn unique_domain(tag: &str) -> Domain {
    static N: AtomicU32 = AtomicU32::new(0);
    let n = N.fetch_add(1, Ordering::Relaxed);
    Domain::from_name(&format!("t{}-{n}-{tag}", std::process::id())).unwrap()
}

/// Asserts that `domain` has no files left, then removes its marker.
fn assert_clean(domain: &Domain) {
    assert_eq!(domain.leftovers(), Vec::<std::path::PathBuf>::new());
    domain.remove_marker().unwrap();
    assert!(domain.marker().is_none());
}

fn header(seq: u64, width: u32, height: u32) -> FrameHeader {
    FrameHeader::grey8(seq, Timestamps::captured_at(monotonic_ns()), width, height)
}

fn fill(loan: &mut FrameLoan<'_>, seed: u8) {
    for (i, p) in loan.pixels_mut().iter_mut().enumerate() {
        *p = (i as u8).wrapping_mul(31).wrapping_add(seed);
    }
}

#[test]
fn frame_pixels_written_into_the_loan_arrive_in_place() {
    let domain = unique_domain("frame");
    {
        let cam = domain.node("camera").unwrap();
        let trk = domain.node("tracker").unwrap();
        let (w, h) = (64, 48);
        let tx = FrameSender::new(&cam, (w * h) as usize).unwrap();
        let rx = FrameReceiver::new(&trk).unwrap();
        assert!(domain.service_exists(FRAMES).unwrap());

        let mut loan = tx.loan_frame(header(7, w, h)).unwrap();
        assert_eq!(loan.pixels().len(), (w * h) as usize);
        fill(&mut loan, 3);
        loan.send().unwrap();

        let frame = rx.latest().unwrap().expect("a frame");
        assert_eq!(frame.header().seq, 7);
        assert_eq!((frame.header().width, frame.header().height), (w, h));
        assert_ne!(frame.header().stamps.captured, 0);
        for (i, p) in frame.pixels().iter().enumerate() {
            assert_eq!(*p, (i as u8).wrapping_mul(31).wrapping_add(3), "pixel {i}");
        }
        assert_eq!(frame.row(1).len(), w as usize);
        assert_eq!(frame.row(1)[0], frame.pixels()[w as usize]);
        assert!(rx.latest().unwrap().is_none());
    }
    assert!(!domain.service_exists(FRAMES).unwrap());
    assert_clean(&domain);
}

#[test]
fn latest_frame_wins() {
    let domain = unique_domain("latest");
    {
        let node = domain.node("n").unwrap();
        let tx = FrameSender::new(&node, 16).unwrap();
        let rx = FrameReceiver::new(&node).unwrap();
        for seq in 0..10 {
            let mut loan = tx.loan_frame(header(seq, 4, 4)).unwrap();
            fill(&mut loan, seq as u8);
            loan.send().unwrap();
        }
        let first = rx.receive().unwrap().expect("one frame");
        assert_eq!(first.header().seq, 9);
        assert_eq!(first.pixels()[0], 9);
        assert!(
            rx.receive().unwrap().is_none(),
            "only the last frame is queued"
        );
    }
    assert_clean(&domain);
}

#[test]
fn frame_larger_than_reserved_or_inconsistent_is_refused() {
    let domain = unique_domain("big");
    {
        let node = domain.node("n").unwrap();
        let tx = FrameSender::new(&node, 16).unwrap();
        let err = tx.loan_frame(header(0, 5, 4)).unwrap_err();
        assert!(matches!(
            err,
            MessagesError::FrameTooLarge {
                len: 20,
                max: 16,
                ..
            }
        ));
        let bad = FrameHeader {
            stride: 2,
            ..header(0, 4, 4)
        };
        assert!(matches!(
            tx.loan_frame(bad).unwrap_err(),
            MessagesError::BadFrame(FrameError::StrideTooSmall { .. })
        ));
    }
    assert_clean(&domain);
}

#[test]
fn a_second_frame_publisher_fails_with_a_clear_error() {
    let domain = unique_domain("second");
    {
        let a = domain.node("sim").unwrap();
        let b = domain.node("camera").unwrap();
        let _first = FrameSender::new(&a, 1024).unwrap();
        let err = FrameSender::new(&b, 1024).unwrap_err();
        assert!(
            matches!(
                err,
                MessagesError::PublisherTaken {
                    service: FRAMES,
                    max: 1,
                    ..
                }
            ),
            "{err:?}"
        );
        let text = err.to_string();
        assert!(
            text.contains("pushq/frames") && text.contains(&domain.prefix()),
            "{text}"
        );
        assert!(!text.contains('\n'));
        // Subscribers are still welcome.
        FrameReceiver::new(&b).unwrap();
    }
    assert_clean(&domain);
}

#[test]
fn two_domains_do_not_see_each_other() {
    let one = unique_domain("one");
    let two = unique_domain("two");
    {
        let n1 = one.node("a").unwrap();
        let n2 = two.node("b").unwrap();
        let tx1 = FrameSender::new(&n1, 16).unwrap();
        // The second domain has its own single frame publisher slot.
        let tx2 = FrameSender::new(&n2, 16).unwrap();
        let rx2 = FrameReceiver::new(&n2).unwrap();
        let states1 = StateSender::new(&n1).unwrap();
        assert!(!two.service_exists(STATE).unwrap());
        assert!(one.service_exists(STATE).unwrap());

        tx1.loan_frame(header(1, 4, 4)).unwrap().send().unwrap();
        states1
            .send(TrackedState::empty(1, Timestamps::NONE))
            .unwrap();
        assert!(rx2.latest().unwrap().is_none());

        let mut loan = tx2.loan_frame(header(2, 4, 4)).unwrap();
        fill(&mut loan, 0);
        loan.send().unwrap();
        assert_eq!(rx2.latest().unwrap().unwrap().header().seq, 2);
    }
    assert_clean(&one);
    assert_clean(&two);
}

#[test]
fn state_round_trip() {
    let domain = unique_domain("state");
    {
        let trk = domain.node("tracker").unwrap();
        let lrn = domain.node("learner").unwrap();
        let tx = StateSender::new(&trk).unwrap();
        let rx = StateReceiver::new(&lrn).unwrap();
        let mut s = TrackedState::empty(42, Timestamps::captured_at(5));
        s.set_tool(TrackedPoint {
            px: [10.5, 20.25],
            mm: [1.0, 2.0],
        });
        for i in 0..3 {
            s.push_ball(TrackedBall {
                id: i,
                flags: 0,
                px: [i as f64, 0.0],
                mm: [0.0, i as f64],
            })
            .unwrap();
        }
        s.flags |= TrackedState::BALLS_MERGED;
        tx.send(s).unwrap();
        let got = rx.latest().unwrap().expect("a state");
        assert_eq!(*got, s);
        assert_eq!(got.balls().len(), 3);
        assert_eq!(got.balls()[2].mm, [0.0, 2.0]);
        assert_eq!(got.tool().unwrap().px, [10.5, 20.25]);
    }
    assert_clean(&domain);
}

#[test]
fn a_state_filled_in_its_loan_arrives_as_written_and_a_dropped_loan_sends_nothing() {
    let domain = unique_domain("loan");
    {
        let trk = domain.node("tracker").unwrap();
        let lrn = domain.node("learner").unwrap();
        let tx = StateSender::new(&trk).unwrap();
        let rx = StateReceiver::new(&lrn).unwrap();
        let unsent = tx.loan(TrackedState::empty(1, Timestamps::NONE)).unwrap();
        drop(unsent);
        assert!(
            rx.receive().unwrap().is_none(),
            "a dropped loan is not sent"
        );

        let mut s = tx
            .loan(TrackedState::empty(7, Timestamps::captured_at(3)))
            .unwrap();
        s.push_ball(TrackedBall {
            id: 9,
            flags: 0,
            px: [1.5, 2.5],
            mm: [0.1, 0.2],
        })
        .unwrap();
        s.stamps.tracker_published = 11;
        s.send().unwrap();
        let got = rx.latest().unwrap().expect("the loaned state");
        assert_eq!(got.frame_seq, 7);
        assert_eq!(got.stamps.captured, 3);
        assert_eq!(got.stamps.tracker_published, 11);
        assert_eq!(got.balls()[0].id, 9);
    }
    assert_clean(&domain);
}

#[test]
fn commands_arrive_in_order_and_a_full_queue_is_reported_not_dropped() {
    let domain = unique_domain("cmd");
    {
        let lrn = domain.node("learner").unwrap();
        let mot = domain.node("motor").unwrap();
        let tx = CommandSender::new(&lrn).unwrap();
        let rx = CommandReceiver::new(&mot).unwrap();
        let buffer = COMMAND_QOS.buffer as u64;
        for k in 0..buffer {
            let action = Action::from_index(k as usize % 9);
            tx.send(MotorCommand::new(k, k, Timestamps::NONE, action))
                .unwrap();
        }
        let err = tx
            .send(MotorCommand::new(buffer, buffer, Timestamps::NONE, None))
            .unwrap_err();
        assert!(
            matches!(err, MessagesError::Undelivered { service: COMMAND }),
            "{err:?}"
        );

        let mut got = Vec::new();
        assert_eq!(rx.drain(|c| got.push(*c)).unwrap(), buffer as usize);
        let seqs: Vec<u64> = got.iter().map(|c| c.command_seq).collect();
        assert_eq!(seqs, (0..buffer).collect::<Vec<_>>());
        assert_eq!(got[0].action(), Ok(Some(Action::East)));
        assert_eq!(got[8].action(), Ok(None), "index 8 encodes as STOP");
        // Room again after draining.
        tx.send(MotorCommand::new(
            99,
            99,
            Timestamps::NONE,
            Some(Action::West),
        ))
        .unwrap();
        assert_eq!(
            rx.latest().unwrap().unwrap().action(),
            Ok(Some(Action::West))
        );
    }
    assert_clean(&domain);
}

#[test]
fn stats_round_trip_with_history_for_late_subscribers() {
    let domain = unique_domain("stats");
    {
        let lrn = domain.node("learner").unwrap();
        let mon = domain.node("monitor").unwrap();
        let tx = StatsSender::new(&lrn).unwrap();
        let stats = LearningStats {
            steps: 1000,
            avg_reward: -0.25,
            window: 100,
            epsilon: 0.1,
            last_checkpoint_step: 900,
            last_checkpoint_ns: 12345,
            frozen: 1,
            reserved: [0; 7],
            not_executed: 0,
            unanswered: 0,
        };
        tx.send(stats).unwrap();
        // Subscribes after the send: history 1 delivers the last stats on the next send.
        let rx = StatsReceiver::new(&mon).unwrap();
        let next = LearningStats {
            steps: 1001,
            ..stats
        };
        tx.send(next).unwrap();
        let mut got = Vec::new();
        rx.drain(|s| got.push(*s)).unwrap();
        assert_eq!(got, vec![stats, next]);
        assert!(got[0].is_frozen());
    }
    assert_clean(&domain);
}

#[test]
fn truth_round_trip() {
    let domain = unique_domain("truth");
    {
        let sim = domain.node("sim").unwrap();
        let eval = domain.node("eval").unwrap();
        let tx = TruthSender::new(&sim).unwrap();
        let rx = TruthReceiver::new(&eval).unwrap();
        let mut t = GroundTruth::empty(3, Timestamps::captured_at(9));
        t.magnet_mm = [1.0, 2.0];
        t.tool_mm = [1.5, 2.5];
        t.tool_px = [8.0, 13.5];
        t.ball_count = 2;
        t.balls_mm[1] = [7.0, 8.0];
        t.balls_px[1] = [37.0, 43.0];
        t.replaced = 0b10;
        tx.send(t).unwrap();
        let got = rx.latest().unwrap().unwrap();
        assert_eq!(*got, t);
        assert_eq!(got.balls_px()[1], [37.0, 43.0]);
        assert!(got.was_replaced(1));
    }
    assert_clean(&domain);
}

#[test]
fn waitset_wakes_on_send_from_another_thread() {
    let domain = unique_domain("wake");
    {
        let node = domain.node("learner").unwrap();
        let rx = StateReceiver::new(&node).unwrap();
        let ws = waitset().unwrap();
        let guard = rx.attach(&ws).unwrap();

        let sender_domain = domain.clone();
        let (ready_tx, ready_rx) = std::sync::mpsc::channel();
        let (go_tx, go_rx) = std::sync::mpsc::channel::<()>();
        let sender = std::thread::spawn(move || {
            // ipc ports are not Send: the sender lives on its own thread and node.
            let node = sender_domain.node("tracker").unwrap();
            let tx = StateSender::new(&node).unwrap();
            ready_tx.send(()).unwrap();
            go_rx.recv().unwrap();
            tx.send(TrackedState::empty(77, Timestamps::NONE)).unwrap();
            // Keep the publisher until the receiver has the sample.
            go_rx.recv().ok();
        });
        ready_rx.recv().unwrap();

        // Nothing sent yet: a short wait times out without waking the callback.
        let mut woken = 0;
        ws.wait_and_process_once_with_timeout(
            |_| {
                woken += 1;
                CallbackProgression::Continue
            },
            Duration::from_millis(20),
        )
        .unwrap();
        assert_eq!(woken, 0);

        go_tx.send(()).unwrap();
        let mut got = Vec::new();
        // Generous timeout: only a missing wake-up makes this fail.
        ws.wait_and_process_once_with_timeout(
            |id| {
                if id.has_event_from(&guard) {
                    rx.drain(|s| got.push(s.frame_seq)).unwrap();
                }
                CallbackProgression::Continue
            },
            Duration::from_secs(30),
        )
        .unwrap();
        assert_eq!(got, vec![77]);

        // Events and samples were consumed: the next wait does not wake at once.
        let mut spurious = 0;
        ws.wait_and_process_once_with_timeout(
            |_| {
                spurious += 1;
                CallbackProgression::Continue
            },
            Duration::from_millis(20),
        )
        .unwrap();
        assert_eq!(spurious, 0);
        drop(go_tx);
        sender.join().unwrap();
    }
    assert_clean(&domain);
}

#[test]
fn deadline_fires_when_nothing_arrives() {
    let domain = unique_domain("deadline");
    {
        let node = domain.node("motor").unwrap();
        let rx = CommandReceiver::new(&node).unwrap();
        let ws = waitset().unwrap();
        let guard = rx.attach_deadline(&ws, Duration::from_millis(5)).unwrap();
        let mut missed = false;
        ws.wait_and_process_once(|id| {
            missed = id.has_missed_deadline(&guard);
            CallbackProgression::Stop
        })
        .unwrap();
        assert!(missed);
    }
    assert_clean(&domain);
}

/// Child-process half of `dead_node_is_cleaned_up`; a no-op in a normal test run.
#[test]
fn dead_node_helper() {
    let Ok(name) = std::env::var(CHILD_DOMAIN_ENV) else {
        return;
    };
    let domain = Domain::from_name(&name).unwrap();
    let node = domain.node("doomed").unwrap();
    let _frames = FrameSender::new(&node, 4096).unwrap();
    let _states = StateSender::new(&node).unwrap();
    let _commands = CommandReceiver::new(&node).unwrap();
    println!("READY");
    loop {
        std::thread::sleep(Duration::from_secs(1));
    }
}

#[test]
fn dead_node_is_cleaned_up() {
    let domain = unique_domain("dead");
    let mut child = Command::new(std::env::current_exe().unwrap())
        .args([
            "--exact",
            "dead_node_helper",
            "--nocapture",
            "--test-threads=1",
        ])
        .env(CHILD_DOMAIN_ENV, domain.name())
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    loop {
        let line = lines.next().expect("child exited before READY").unwrap();
        if line.contains("READY") {
            break;
        }
    }
    assert!(domain.service_exists(FRAMES).unwrap());
    child.kill().unwrap(); // SIGKILL: no destructor runs
    child.wait().unwrap();

    assert_eq!(domain.node_counts().unwrap().dead, 1);
    assert!(domain.has_leftovers());
    assert_eq!(domain.cleanup_dead_nodes().unwrap(), 1);
    assert_eq!(domain.node_counts().unwrap(), NodeCounts::default());
    assert!(!domain.service_exists(FRAMES).unwrap());
    assert_clean(&domain);

    // The publisher slot of the dead sim is free again.
    {
        let node = domain.node("camera").unwrap();
        FrameSender::new(&node, 4096).unwrap();
    }
    assert_clean(&domain);
}

#[test]
fn purge_refuses_while_a_node_is_alive_and_removes_debris_otherwise() {
    let domain = unique_domain("purge");
    {
        let node = domain.node("alive").unwrap();
        let _tx = StateSender::new(&node).unwrap();
        assert_eq!(domain.purge_if_idle().unwrap(), 0);
        assert!(domain.has_leftovers());
    }
    // Debris such as a crash in the middle of a service creation leaves behind.
    let stray = std::path::Path::new("/dev/shm").join(format!("{}stray.dynamic", domain.prefix()));
    std::fs::write(&stray, b"x").unwrap();
    assert!(domain.has_leftovers());
    assert!(
        domain.purge_if_idle().unwrap() >= 2,
        "stray file and marker"
    );
    assert!(!stray.exists());
    assert!(domain.marker().is_none());
    assert!(!domain.has_leftovers());
}
