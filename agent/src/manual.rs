//! The hand-written policy of §7: approach the prey, wait until two predators are adjacent to
//! it, then a convention decides who moves in.
//!
//! Every predator computes the *joint* manual action from its own observation (which shows all
//! predators and the prey) and takes its own part, so no communication is needed and the
//! predators always agree. Convention: predators decide in index order; each avoids the prey's
//! cell, the other predators' current cells and the cells chosen by lower-numbered predators
//! (so there is never a collision); when at least two predators are adjacent to the prey the
//! lowest-numbered adjacent one moves in while the other adjacent ones stay (so a move onto the
//! prey is always supported). Under the default move order it is never penalised.

use protocol::{Action, Grid, Observation, Pos, MAX_AGENTS, NUM_ACTIONS};

/// Shortest-path distances to `target` avoiding `blocked` cells (`u32::MAX`: unreachable).
fn distances_to(grid: Grid, target: Pos, blocked: &[Pos]) -> Vec<u32> {
    let mut dist = vec![u32::MAX; grid.cells()];
    let mut queue = std::collections::VecDeque::new();
    dist[grid.cell_index(target)] = 0;
    queue.push_back(target);
    while let Some(p) = queue.pop_front() {
        let d = dist[grid.cell_index(p)];
        for a in &Action::ALL[1..] {
            let q = grid.step(p, *a);
            let qi = grid.cell_index(q);
            if dist[qi] == u32::MAX && !blocked.contains(&q) {
                dist[qi] = d + 1;
                queue.push_back(q);
            }
        }
    }
    dist
}

/// The joint manual action for the state seen in `obs`; entry `i` is predator i's action.
///
/// The prey's free neighbour cells are assigned to the predators (the assignment with the least
/// total path length, ties to the lower-numbered predator); each predator walks along a
/// shortest path around the prey and the other predators towards its cell and waits there.
pub fn manual_joint_action(obs: &Observation, grid: Grid) -> [Action; MAX_AGENTS] {
    let n = obs.predators as usize;
    let origin = Pos { x: 0, y: 0 };
    let prey = grid.apply(origin, obs.prey);
    let mut pos = [origin; MAX_AGENTS];
    for (i, p) in pos.iter_mut().enumerate().take(n) {
        *p = grid.apply(origin, obs.others[i]);
    }
    let mut joint = [Action::None; MAX_AGENTS];
    let adjacent: Vec<usize> = (0..n).filter(|&i| grid.distance(pos[i], prey) == 1).collect();
    if adjacent.len() >= 2 {
        // Capture: the lowest-numbered adjacent predator moves in, the others stay.
        let mover = adjacent[0];
        joint[mover] = Action::ALL.into_iter().find(|&a| grid.step(pos[mover], a) == prey).unwrap_or(Action::None);
        return joint;
    }
    // Cells next to the prey, and each predator's path length to each (around the prey).
    let cells: Vec<Pos> = Action::ALL[1..].iter().map(|&a| grid.step(prey, a)).collect();
    let maps: Vec<Vec<u32>> = cells.iter().map(|&c| distances_to(grid, c, &[prey])).collect();
    let k = n.min(cells.len());
    let mut best: Option<(u64, Vec<usize>)> = None;
    let mut perm: Vec<usize> = Vec::with_capacity(k);
    fn search(
        k: usize,
        n_cells: usize,
        cost: &dyn Fn(usize, usize) -> u64,
        perm: &mut Vec<usize>,
        best: &mut Option<(u64, Vec<usize>)>,
    ) {
        if perm.len() == k {
            let total: u64 = perm.iter().enumerate().map(|(i, &c)| cost(i, c)).sum();
            if best.as_ref().is_none_or(|(b, _)| total < *b) {
                *best = Some((total, perm.clone()));
            }
            return;
        }
        for c in 0..n_cells {
            if !perm.contains(&c) {
                perm.push(c);
                search(k, n_cells, cost, perm, best);
                perm.pop();
            }
        }
    }
    let cost = |i: usize, c: usize| maps[c][grid.cell_index(pos[i])].min(1 << 20) as u64;
    search(k, cells.len(), &cost, &mut perm, &mut best);
    let assigned = best.map(|b| b.1).unwrap_or_default();
    let mut targets: Vec<Pos> = Vec::with_capacity(n);
    for i in 0..n {
        let goal = assigned.get(i).map_or(prey, |&c| cells[c]);
        let mut blocked: Vec<Pos> = vec![prey];
        blocked.extend((0..n).filter(|&j| j != i).map(|j| pos[j]));
        let dist = distances_to(grid, goal, &blocked);
        let here = dist[grid.cell_index(pos[i])];
        let mut action = Action::None;
        let mut best_d = here;
        if grid.distance(pos[i], prey) != 1 || here != 0 {
            for a in Action::ALL.into_iter().take(NUM_ACTIONS).skip(1) {
                let t = grid.step(pos[i], a);
                if blocked.contains(&t) || targets.contains(&t) {
                    continue;
                }
                let d = dist[grid.cell_index(t)];
                if d < best_d {
                    best_d = d;
                    action = a;
                }
            }
        }
        joint[i] = action;
        targets.push(grid.step(pos[i], action));
    }
    joint
}
