//! The store never holds up a step: the engine hands records to one writer thread, and a
//! disk that does not answer delays nothing but itself.

mod support;

use std::sync::{Arc, Mutex, mpsc};
use std::time::Duration;

use servo_server::engine::{Engine, EngineLimits};
use servo_server::error::ServiceError;
use servo_server::store::{Change, Disk, StoreWriter};
use support::{config, measurement, scene};

/// A disk whose every commit waits until the test opens the gate.
struct GatedDisk {
    gate: mpsc::Receiver<()>,
    written: Arc<Mutex<Vec<Change>>>,
}

impl Disk for GatedDisk {
    fn commit(&mut self, changes: &[Change]) -> Result<(), ServiceError> {
        // Blocks until the gate opens (its sender sends or is dropped).
        let _ = self.gate.recv();
        self.written.lock().unwrap().extend_from_slice(changes);
        Ok(())
    }
}

fn saved_config(change: &Change) -> Option<&proto::SessionConfig> {
    match change {
        Change::Save(s) => Some(&s.config),
        Change::Remove(_) => None,
    }
}

#[test]
fn a_disk_that_does_not_answer_delays_no_step() {
    let (open, gate) = mpsc::channel();
    let written = Arc::new(Mutex::new(Vec::new()));
    let disk = GatedDisk {
        gate,
        written: written.clone(),
    };
    let engine = Engine::new(
        EngineLimits::default(),
        Vec::new(),
        Some(StoreWriter::start(disk).unwrap()),
        None,
    )
    .unwrap();
    // The writer is now stuck in the first commit, and stays stuck until the gate opens. The
    // work runs on a thread of its own, so that a step that waited for the disk fails the
    // test (by its deadline) instead of hanging it.
    let engine = Arc::new(engine);
    // Declared after the engine, so dropped before it even when an assertion fails: the
    // engine's drop waits for the writer, which waits for the gate.
    let open = open;
    let (done, finished) = mpsc::channel();
    let worker = {
        let engine = engine.clone();
        std::thread::spawn(move || {
            engine.create(config("slow")).unwrap();
            engine.set_setpoint_points("slow", &scene(0.001)).unwrap();
            for k in 0..50 {
                let r = engine
                    .step("slow", &measurement(k, 0.01 - 0.0002 * k as f64))
                    .unwrap();
                assert_ne!(r.status, proto::StepStatus::Rejected);
            }
            assert_eq!(
                engine.info("slow").unwrap().steps,
                50,
                "every step was taken"
            );
            engine.reset("slow").unwrap();
            let mut again = config("slow");
            again.sigma = 0.3;
            again.setpoint = None;
            engine.configure("slow", again.clone()).unwrap();
            engine.create(config("other")).unwrap();
            engine.delete("other").unwrap();
            assert_eq!(engine.flush(true), 1);
            let _ = done.send(());
        })
    };
    assert!(
        finished.recv_timeout(Duration::from_secs(30)).is_ok(),
        "the steps waited for the disk"
    );
    worker.join().unwrap();
    assert!(
        written.lock().unwrap().is_empty(),
        "nothing reached the disk yet"
    );

    // Open the gate: everything arrives, in the order it was made.
    drop(open);
    engine.sync_store();
    let written = written.lock().unwrap();
    let slow: Vec<&proto::SessionConfig> = written
        .iter()
        .filter_map(saved_config)
        .filter(|c| c.id.as_deref() == Some("slow"))
        .collect();
    assert_eq!(slow.first().map(|c| c.sigma), Some(0.1), "created first");
    assert_eq!(slow.last().map(|c| c.sigma), Some(0.3), "reconfigured last");
    assert_eq!(
        slow.last().unwrap().setpoint,
        Some(scene(0.001)),
        "the set-point kept"
    );
    let other: Vec<&Change> = written
        .iter()
        .filter(|c| match c {
            Change::Save(s) => s.config.id.as_deref() == Some("other"),
            Change::Remove(id) => id == "other",
        })
        .collect();
    assert!(
        matches!(other.as_slice(), [Change::Save(_), Change::Remove(_)]),
        "a deleted session is removed after it was saved, and never saved again: {other:?}"
    );
}
