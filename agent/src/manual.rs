//! The hand-written policy of §7: approach the prey, wait until two predators are adjacent to
//! it, then a convention decides who moves in. With several prey the predators split into
//! hunting groups, one per prey, and each group plays the same policy.
//!
//! Every predator computes the *joint* manual action from its own observation (which shows all
//! predators and the prey) and takes its own part, so no communication is needed and the
//! predators always agree. Convention: predators decide in index order; each avoids the prey's
//! cell, the other predators' current cells and the cells chosen by lower-numbered predators
//! (so there is never a collision); when at least two predators are adjacent to the prey the
//! lowest-numbered adjacent one moves in while the other adjacent ones stay (so a move onto the
//! prey is always supported). Under the default move order it is never penalised.

use world::{Action, Grid, Observation, Pos, MAX_AGENTS, NUM_ACTIONS};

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

/// Which prey each predator hunts (`group[i]`), from the predators' and the prey's cells.
///
/// One prey: all predators. Several: the first `m = min(prey, max(1, n / 2))` prey still on the
/// grid (in prey order) are hunted, so that each gets at least two predators; prey `q` gets
/// `n / m` of them (one more for the first `n % m`). Predators are handed out by increasing
/// distance (ties: lower predator, then lower prey), each to the nearest hunted prey that
/// still has room. Every predator computes the same groups, since all see the same geometry.
fn hunting_groups(grid: Grid, pos: &[Pos], prey: &[Pos]) -> [usize; MAX_AGENTS] {
    let n = pos.len();
    let mut group = [0usize; MAX_AGENTS];
    if prey.len() <= 1 {
        return group;
    }
    let m = prey.len().min((n / 2).max(1));
    let mut room: Vec<usize> = (0..m).map(|q| n / m + usize::from(q < n % m)).collect();
    let mut pairs: Vec<(u32, usize, usize)> =
        (0..n).flat_map(|i| (0..m).map(move |q| (i, q))).map(|(i, q)| (grid.distance(pos[i], prey[q]), i, q)).collect();
    pairs.sort_unstable();
    let mut assigned = [false; MAX_AGENTS];
    for (_, i, q) in pairs {
        if !assigned[i] && room[q] > 0 {
            assigned[i] = true;
            room[q] -= 1;
            group[i] = q;
        }
    }
    group
}

/// The joint manual action for the state seen in `obs`; entry `i` is predator i's action.
///
/// The predators are split into hunting groups, one per prey (`hunting_groups`; with one
/// prey, all of them). In each group: when two members are adjacent to their prey, the
/// lowest-numbered adjacent one moves in and the rest of the group stays (a supported
/// capture). Otherwise the prey's free neighbour cells are assigned to the members (the
/// assignment with the least total path length, ties to the lower-numbered predator; members
/// beyond four head for the prey itself) and each walks along a shortest path around the prey,
/// the other prey and the other predators towards its cell and waits there. Predators move in
/// index order, each avoiding the cells chosen by lower-numbered ones, so there is never a
/// collision, and no predator ever steps onto a prey other than to capture it.
pub fn manual_joint_action(obs: &Observation, grid: Grid) -> [Action; MAX_AGENTS] {
    let n = obs.predators as usize;
    let origin = Pos { x: 0, y: 0 };
    let prey_cells: Vec<Pos> = obs.prey().iter().map(|&o| grid.apply(origin, o)).collect();
    let mut pos = [origin; MAX_AGENTS];
    for (i, p) in pos.iter_mut().enumerate().take(n) {
        *p = grid.apply(origin, obs.others[i]);
    }
    let group = hunting_groups(grid, &pos[..n], &prey_cells);
    let mut joint = [Action::None; MAX_AGENTS];
    // A predator whose action is fixed by a capture (the mover, and the group staying put).
    let mut fixed = [false; MAX_AGENTS];
    // Where each free predator heads.
    let mut goal = [origin; MAX_AGENTS];
    for (q, &prey) in prey_cells.iter().enumerate() {
        let members: Vec<usize> = (0..n).filter(|&i| group[i] == q).collect();
        if members.is_empty() {
            continue;
        }
        let adjacent: Vec<usize> = members.iter().copied().filter(|&i| grid.distance(pos[i], prey) == 1).collect();
        if adjacent.len() >= 2 {
            // Capture: the lowest-numbered adjacent predator moves in, the others stay.
            let mover = adjacent[0];
            joint[mover] = Action::ALL.into_iter().find(|&a| grid.step(pos[mover], a) == prey).unwrap_or(Action::None);
            for &i in &members {
                fixed[i] = true;
            }
            continue;
        }
        // Cells next to the prey, and each member's path length to each (around the prey).
        let cells: Vec<Pos> = Action::ALL[1..].iter().map(|&a| grid.step(prey, a)).collect();
        let maps: Vec<Vec<u32>> = cells.iter().map(|&c| distances_to(grid, c, &prey_cells)).collect();
        let k = members.len().min(cells.len());
        let mut best: Option<(u64, Vec<usize>)> = None;
        let mut perm: Vec<usize> = Vec::with_capacity(k);
        let cost = |m: usize, c: usize| maps[c][grid.cell_index(pos[members[m]])].min(1 << 20) as u64;
        search(k, cells.len(), &cost, &mut perm, &mut best);
        let assigned = best.map(|b| b.1).unwrap_or_default();
        for (m, &i) in members.iter().enumerate() {
            goal[i] = assigned.get(m).map_or(prey, |&c| cells[c]);
        }
    }
    let mut targets: Vec<Pos> = Vec::with_capacity(n);
    for i in 0..n {
        if fixed[i] {
            targets.push(grid.step(pos[i], joint[i]));
            continue;
        }
        let mut blocked: Vec<Pos> = prey_cells.clone();
        blocked.extend((0..n).filter(|&j| j != i).map(|j| pos[j]));
        let dist = distances_to(grid, goal[i], &blocked);
        let here = dist[grid.cell_index(pos[i])];
        let mut action = Action::None;
        let mut best_d = here;
        let next_to_own_prey = grid.distance(pos[i], prey_cells[group[i]]) == 1;
        if !next_to_own_prey || here != 0 {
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

/// The assignment of `k` predators to distinct cells of `n_cells` with the least total cost
/// (`cost(member, cell)`), by exhaustive search (at most 4 cells); the first found wins ties.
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
