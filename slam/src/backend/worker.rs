//! Where the back end runs: in the step, or on a thread beside the front end.
//!
//! On its thread, the closure search of node `i` and the optimisation of the graph as it stood
//! at node `n` run while the front end maps the next scans. What each finds joins the graph
//! when node `i + lag` (`n + lag`) is added: waited for then if the thread has not finished, so
//! what the graph holds after each node never depends on how fast the thread was. A run on a
//! loaded machine gives the same graph, map and trajectory as on an idle one, and a lockstep
//! run stays deterministic. With `lag` 0 both run in the step, as each node comes.

use std::collections::VecDeque;
use std::sync::mpsc;

use crate::graph::{OptimizeConfig, OptimizeReport, PoseGraph};

use super::SlamConfig;
use super::search::{Finished, Job, Searched, Searcher};

/// A message to the thread.
#[derive(Debug)]
enum Msg {
    Finished(Box<Finished>),
    Search(Job),
    Optimize(Box<PoseGraph>),
}

/// What the thread answers, in the order it was asked.
#[derive(Debug)]
pub(super) enum Answer {
    /// A node's closure search.
    Searched(Searched),
    /// The graph sent at `Back::optimize`, optimised.
    Optimized(Box<PoseGraph>, OptimizeReport),
}

/// The thread and what it still owes.
#[derive(Debug)]
pub(super) struct Thread {
    tx: Option<mpsc::Sender<Msg>>,
    rx: mpsc::Receiver<Answer>,
    handle: Option<std::thread::JoinHandle<()>>,
    /// The node at which each owed answer is due, oldest first.
    owed: VecDeque<usize>,
    /// An optimisation is owed.
    optimizing: bool,
    lag: usize,
}

/// The back end's search and optimisation, in the step or on a thread.
#[derive(Debug)]
pub(super) enum Back {
    Inline(Box<Searcher>),
    Thread(Box<Thread>),
}

fn serve(
    mut searcher: Searcher,
    opt: OptimizeConfig,
    jobs: mpsc::Receiver<Msg>,
    answers: mpsc::Sender<Answer>,
) {
    for msg in jobs {
        let answer = match msg {
            Msg::Finished(f) => {
                searcher.finish(*f);
                continue;
            }
            Msg::Search(job) => Answer::Searched(searcher.search(&job)),
            Msg::Optimize(mut g) => {
                let r = g.optimize(&opt);
                Answer::Optimized(g, r)
            }
        };
        if answers.send(answer).is_err() {
            break;
        }
    }
}

impl Back {
    /// In the step when `cfg.closure_lag_nodes` is 0, else on a thread of its own.
    pub fn new(cfg: SlamConfig) -> Self {
        let searcher = Searcher::new(cfg);
        if cfg.closure_lag_nodes == 0 {
            return Back::Inline(Box::new(searcher));
        }
        let (tx, jobs) = mpsc::channel::<Msg>();
        let (answers, rx) = mpsc::channel::<Answer>();
        let spawned = std::thread::Builder::new()
            .name("slam-back-end".into())
            .spawn(move || serve(searcher, cfg.optimize, jobs, answers));
        match spawned {
            Ok(handle) => Back::Thread(Box::new(Thread {
                tx: Some(tx),
                rx,
                handle: Some(handle),
                owed: VecDeque::new(),
                optimizing: false,
                lag: cfg.closure_lag_nodes,
            })),
            Err(e) => {
                // No thread to be had: the same work in the step (the graph then differs from
                // the thread's as it does with `closure_lag_nodes: 0`).
                tracing::warn!("SLAM back end: no thread ({e}); searching in the step");
                Back::Inline(Box::new(Searcher::new(cfg)))
            }
        }
    }

    /// A submap is finished: the searcher takes its grid.
    pub fn finish(&mut self, f: Finished) {
        match self {
            Back::Inline(s) => s.finish(f),
            Back::Thread(t) => t.send(Msg::Finished(Box::new(f))),
        }
    }

    /// Searches `job`: at once in the step (the answer is returned), or on the thread (the
    /// answer comes from [`Back::due_at`] at node `job.i + lag`).
    pub fn search(&mut self, job: Job) -> Option<Searched> {
        match self {
            Back::Inline(s) => Some(s.search(&job)),
            Back::Thread(t) => {
                t.owed.push_back(job.i + t.lag);
                t.send(Msg::Search(job));
                None
            }
        }
    }

    /// On the thread: whether an optimisation is owed (only one is asked for at a time).
    pub fn optimizing(&self) -> bool {
        matches!(self, Back::Thread(t) if t.optimizing)
    }

    /// On the thread: optimises `graph` (the graph as it stands at node `n`), the answer due at
    /// node `n + lag`. `false` in the step: the caller optimises there.
    pub fn optimize(&mut self, graph: &PoseGraph, n: usize) -> bool {
        match self {
            Back::Inline(_) => false,
            Back::Thread(t) => {
                t.owed.push_back(n + t.lag);
                t.optimizing = true;
                t.send(Msg::Optimize(Box::new(graph.clone())));
                true
            }
        }
    }

    /// The answers due once node `i` is in, in the order they were asked for (waited for).
    pub fn due_at(&mut self, i: usize) -> Vec<Answer> {
        match self {
            Back::Inline(_) => Vec::new(),
            Back::Thread(t) => t.due(|n| n <= i),
        }
    }

    /// Every answer still owed (the end of the run).
    pub fn drain(&mut self) -> Vec<Answer> {
        match self {
            Back::Inline(_) => Vec::new(),
            Back::Thread(t) => t.due(|_| true),
        }
    }
}

impl Thread {
    fn send(&mut self, msg: Msg) {
        let sent = self.tx.as_ref().is_some_and(|tx| tx.send(msg).is_ok());
        if !sent {
            self.lost();
        }
    }

    /// Waits for the owed answers that `due` picks, oldest first.
    fn due(&mut self, due: impl Fn(usize) -> bool) -> Vec<Answer> {
        let mut out = Vec::new();
        while self.owed.front().is_some_and(|&n| due(n)) {
            match self.rx.recv() {
                Ok(a) => {
                    self.owed.pop_front();
                    if matches!(a, Answer::Optimized(..)) {
                        self.optimizing = false;
                    }
                    out.push(a);
                }
                Err(_) => self.lost(),
            }
        }
        out
    }

    /// The thread is gone: it panicked (a bug). Its panic goes on in the caller's thread, as it
    /// would have had the work run there.
    fn lost(&mut self) -> ! {
        self.tx = None;
        match self.handle.take().map(std::thread::JoinHandle::join) {
            Some(Err(panic)) => std::panic::resume_unwind(panic),
            _ => panic!("the SLAM back end's thread ended early"),
        }
    }
}

impl Drop for Thread {
    fn drop(&mut self) {
        // Closing the channel ends the thread's loop once it has done what it was sent.
        self.tx = None;
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}
