//! The bounded queue between ingest and the runner: one FIFO lane per sender, served round-robin,
//! with a total cost budget. When a push would exceed the budget, the oldest item of the lane
//! holding the most cost is dropped and counted, so a flood from one sender evicts that sender's
//! own backlog, not another actor's single chunk of a sync batch. Memory stays bounded whatever
//! arrives, and nothing ever blocks the transport's receive path.
//!
//! Every operation is O(log lanes): a flood of distinct sender names cannot make a push slow.

use std::collections::{BTreeMap, BTreeSet, HashMap, VecDeque};
use std::sync::Mutex;

use tokio::sync::Notify;

/// What the queue holds and has dropped, for metrics.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct QueueStats {
    pub items: u64,
    pub cost: u64,
    /// Largest total cost ever held: at most the budget, or one item if a single item exceeds it.
    pub peak_cost: u64,
    /// Items dropped (oldest of the heaviest lane) to stay within the budget.
    pub evicted: u64,
    pub evicted_cost: u64,
}

struct Lane<T> {
    items: VecDeque<(u64, T)>,
    cost: u64,
    /// This lane's place in the service order (a key of `State::turns`).
    turn: u64,
}

struct State<T> {
    lanes: HashMap<String, Lane<T>>,
    /// Non-empty lanes in service order: the first is served next, then goes to the back.
    turns: BTreeMap<u64, String>,
    /// (cost, lane) of every non-empty lane: the last is the heaviest, evicted from first.
    by_cost: BTreeSet<(u64, String)>,
    next_turn: u64,
    stats: QueueStats,
}

pub struct FairQueue<T> {
    budget: u64,
    state: Mutex<State<T>>,
    ready: Notify,
}

impl<T> FairQueue<T> {
    /// A queue holding at most `budget` cost units (bytes, for ingest) across all lanes.
    pub fn new(budget: u64) -> FairQueue<T> {
        FairQueue {
            budget,
            state: Mutex::new(State {
                lanes: HashMap::new(),
                turns: BTreeMap::new(),
                by_cost: BTreeSet::new(),
                next_turn: 0,
                stats: QueueStats::default(),
            }),
            ready: Notify::new(),
        }
    }

    /// Appends `item` to `lane`, first dropping the oldest items of the heaviest lanes while the
    /// total would exceed the budget. An item larger than the whole budget is held alone.
    pub fn push(&self, lane: &str, cost: u64, item: T) {
        let mut st = self.state.lock().expect("queue lock");
        while st.stats.cost + cost > self.budget && st.evict_one() {}
        let State { lanes, turns, by_cost, next_turn, stats } = &mut *st;
        let l = lanes.entry(lane.to_string()).or_insert_with(|| {
            *next_turn += 1;
            turns.insert(*next_turn, lane.to_string());
            Lane { items: VecDeque::new(), cost: 0, turn: *next_turn }
        });
        by_cost.remove(&(l.cost, lane.to_string()));
        l.cost += cost;
        l.items.push_back((cost, item));
        by_cost.insert((l.cost, lane.to_string()));
        stats.items += 1;
        stats.cost += cost;
        stats.peak_cost = stats.peak_cost.max(stats.cost);
        drop(st);
        self.ready.notify_one();
    }

    /// The next item in round-robin order over lanes (FIFO within a lane), if any.
    pub fn try_pop(&self) -> Option<T> {
        let mut st = self.state.lock().expect("queue lock");
        let (_, lane) = st.turns.pop_first()?;
        let (_, item) = st.take_front(&lane).expect("a lane in the service order has items");
        let State { lanes, turns, next_turn, .. } = &mut *st;
        if let Some(l) = lanes.get_mut(&lane) {
            *next_turn += 1;
            l.turn = *next_turn;
            turns.insert(*next_turn, lane);
        }
        Some(item)
    }

    /// Waits for the next item (one consumer).
    pub async fn pop(&self) -> T {
        loop {
            if let Some(item) = self.try_pop() {
                return item;
            }
            // A push between `try_pop` and here leaves a permit, so no wake-up is lost.
            self.ready.notified().await;
        }
    }

    pub fn stats(&self) -> QueueStats {
        self.state.lock().expect("queue lock").stats
    }
}

impl<T> State<T> {
    /// Removes the front item of `lane`, keeping the indexes in step; an emptied lane is removed
    /// (its turn too, unless the caller already took it).
    fn take_front(&mut self, lane: &str) -> Option<(u64, T)> {
        let l = self.lanes.get_mut(lane)?;
        let (cost, item) = l.items.pop_front()?;
        self.by_cost.remove(&(l.cost, lane.to_string()));
        l.cost -= cost;
        if l.items.is_empty() {
            let turn = l.turn;
            self.lanes.remove(lane);
            self.turns.remove(&turn);
        } else {
            self.by_cost.insert((l.cost, lane.to_string()));
        }
        self.stats.items -= 1;
        self.stats.cost -= cost;
        Some((cost, item))
    }

    /// Drops the oldest item of the heaviest lane; false when the queue is empty.
    fn evict_one(&mut self) -> bool {
        let Some((_, lane)) = self.by_cost.last().cloned() else { return false };
        let Some((cost, _)) = self.take_front(&lane) else { return false };
        self.stats.evicted += 1;
        self.stats.evicted_cost += cost;
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn drain(q: &FairQueue<(String, u32)>) -> Vec<(String, u32)> {
        std::iter::from_fn(|| q.try_pop()).collect()
    }

    #[test]
    fn lanes_are_fifo_and_served_round_robin() {
        let q = FairQueue::new(1000);
        for i in 0..3 {
            q.push("a", 1, ("a".to_string(), i));
        }
        q.push("b", 1, ("b".to_string(), 0));
        let order: Vec<_> = drain(&q).into_iter().map(|(l, i)| format!("{l}{i}")).collect();
        assert_eq!(order, ["a0", "b0", "a1", "a2"]);
        assert_eq!(q.stats().items, 0);
        assert_eq!(q.stats().cost, 0);
    }

    /// A flood from one sender, never drained, holds at most the budget; it loses its own oldest
    /// items, counted, while a quiet sender's one item survives.
    #[test]
    fn a_flood_is_bounded_counted_and_evicts_only_the_flooder() {
        let (budget, cost, n) = (10_000u64, 300u64, 100_000u32);
        let q = FairQueue::new(budget);
        q.push("good", 2_000, ("good".to_string(), 0));
        for i in 0..n {
            q.push("flood", cost, ("flood".to_string(), i));
            assert!(q.stats().cost <= budget);
        }
        let s = q.stats();
        let kept = (budget - 2_000) / cost;
        assert_eq!(s.items, kept + 1);
        assert_eq!(s.evicted, n as u64 - kept);
        assert_eq!(s.evicted_cost, s.evicted * cost);
        assert!(s.peak_cost <= budget);
        let items = drain(&q);
        assert_eq!(items[0], ("good".to_string(), 0), "the quiet sender is served first and was not evicted");
        // The flooder's newest items are the ones kept.
        let flood: Vec<u32> = items[1..].iter().map(|(_, i)| *i).collect();
        assert_eq!(flood, (n - kept as u32..n).collect::<Vec<_>>());
    }

    /// Many distinct senders (one item each) are bounded by the same budget, and the index
    /// structures shrink with the lanes.
    #[test]
    fn many_senders_are_bounded_too() {
        let q = FairQueue::new(1_000);
        for i in 0..50_000u32 {
            q.push(&format!("s{i}"), 10, (String::new(), i));
        }
        assert_eq!(q.stats().items, 100);
        assert_eq!(q.stats().evicted, 49_900);
        let st = q.state.lock().unwrap();
        assert_eq!((st.lanes.len(), st.turns.len(), st.by_cost.len()), (100, 100, 100));
    }

    #[test]
    fn an_item_over_the_budget_is_held_alone() {
        let q = FairQueue::new(100);
        q.push("a", 10, ("a".to_string(), 0));
        q.push("b", 500, ("b".to_string(), 1));
        assert_eq!(q.stats().items, 1);
        assert_eq!(q.try_pop(), Some(("b".to_string(), 1)));
    }

    #[tokio::test]
    async fn pop_waits_for_a_push() {
        let q = std::sync::Arc::new(FairQueue::new(100));
        let waiter = tokio::spawn({
            let q = q.clone();
            async move { q.pop().await }
        });
        tokio::time::sleep(std::time::Duration::from_millis(20)).await;
        q.push("a", 1, 7u32);
        assert_eq!(tokio::time::timeout(std::time::Duration::from_secs(5), waiter).await.unwrap().unwrap(), 7);
    }
}
