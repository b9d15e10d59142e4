//! Every run the paper's sweeps expand to travels to a peer over Zenoh as an assignment and
//! arrives intact: the same resolved config, hence the same run id.

use std::time::Duration;

use integration::{eventually, free_endpoint, workspace_path};
use protocol::*;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn expanded_runs_travel_the_wire_intact() {
    let mut runs = Vec::new();
    for file in ["sweeps/smoke.yaml", "sweeps/ablation.yaml", "sweeps/methods.yaml"] {
        let sweep = spec::load(&workspace_path!(file)).unwrap();
        runs.extend(sweep.runs());
    }
    assert!(runs.len() >= 8 + 12, "{} runs", runs.len());

    let endpoint = free_endpoint().unwrap();
    let coordinator =
        Bus::open(&BusConfig { listen: vec![endpoint.clone()], ..BusConfig::default() })
            .await
            .unwrap();
    let peer =
        Bus::open(&BusConfig { connect: vec![endpoint], ..BusConfig::default() }).await.unwrap();
    let keys = Keys::new("wire-test").unwrap();

    // A coordinator that hands out the runs in order, one per work request.
    let mut requests = coordinator.serve(&keys.work()).await.unwrap();
    let served = runs.clone();
    tokio::spawn(async move {
        let mut next = served.into_iter();
        while let Some(request) = requests.next().await {
            let work = match next.next() {
                Some(run) => Work::Train(Assignment {
                    attempt: Attempt { work: run.id.into(), number: 1 },
                    spec: run.spec,
                    resume: None,
                    lease_ms: 10_000,
                }),
                None => Work::Finished,
            };
            request.reply(&Message::Work(work)).await.unwrap();
        }
    });

    let ask = Message::WorkRequest(WorkRequest { peer: Id::random(), role: Role::Trainer });
    let first = eventually(Duration::from_secs(10), || async {
        peer.query(&keys.work(), &ask, Duration::from_secs(1)).await.ok()
    })
    .await
    .expect("the coordinator's queryable never answered");
    let mut received = vec![first];
    loop {
        let reply = peer.query(&keys.work(), &ask, Duration::from_secs(5)).await.unwrap();
        if reply == Message::Work(Work::Finished) {
            break;
        }
        received.push(reply);
    }

    assert_eq!(received.len(), runs.len());
    for (run, reply) in runs.iter().zip(received) {
        let Message::Work(Work::Train(assignment)) = reply else {
            panic!("expected an assignment, got {reply:?}");
        };
        assert_eq!(assignment.spec, run.spec, "{}", run.label);
        assert_eq!(assignment.attempt.work, Id::from(run.id));
        assert_eq!(spec::run_id(&assignment.spec), run.id, "{}", run.label);
    }
}
