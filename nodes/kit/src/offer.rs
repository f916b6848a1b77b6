//! "Offer the first sample until it is answered" ([`Offer`]), as a lockstep clock does with
//! its tick 0: plain code of a node's core, on the kit's clock.

use std::time::Duration;

/// Keeps a first sample on offer until it is answered, as a lockstep clock does with its
/// tick 0 (a reader that came up late, or missed the put, gets it again): a timer every
/// `every`, and a failure once `limit` has passed unanswered.
#[derive(Debug, Clone, Copy)]
pub struct Offer {
    every: Duration,
    deadline: Duration,
    next: Duration,
    answered: bool,
}

/// What an [`Offer`] says when its timer fires.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OfferDue {
    /// Publish the sample (again).
    Send,
    /// Not yet (the timer fired early, or the offer was answered).
    Wait,
    /// Nobody answered within the limit.
    GiveUp,
}

impl Offer {
    /// An offer made at `now`, repeated every `every`, given up after `limit`.
    pub fn new(now: Duration, every: Duration, limit: Duration) -> Self {
        Self {
            every,
            deadline: now + limit,
            next: now,
            answered: false,
        }
    }

    /// The answer came: no more offers.
    pub fn answered(&mut self) {
        self.answered = true;
    }

    /// Whether the answer came.
    pub fn is_answered(&self) -> bool {
        self.answered
    }

    /// When the offer next wants its timer.
    pub fn next_timer(&self) -> Option<Duration> {
        (!self.answered).then(|| self.next.min(self.deadline))
    }

    /// The timer fired at `now`.
    pub fn due(&mut self, now: Duration) -> OfferDue {
        if self.answered {
            OfferDue::Wait
        } else if now >= self.deadline {
            OfferDue::GiveUp
        } else if now >= self.next {
            self.next = now + self.every;
            OfferDue::Send
        } else {
            OfferDue::Wait
        }
    }
}
