//! How a [`CholeskyFactor`](super::CholeskyFactor) keeps its columns, and how they are split so
//! that two threads can each substitute half of the factor.
//!
//! The steps, at factorization time:
//! 1. **The elimination tree** of the factor (a column's parent is its first row below the
//!    diagonal): a column depends only on its descendants, so disjoint subtrees can be
//!    substituted at the same time.
//! 2. **The split** (`split`): the columns nearest the root (the *top*) are taken out one by one,
//!    the largest subtree first, while what they leave behind is still too unbalanced to share
//!    between two threads; the subtrees left are dealt to two *parts* of about equal work
//!    (largest first, to the lighter part).
//! 3. **The relabelling** (`relabel`): the columns are renumbered part one, part two, then the
//!    top, each in its old order (still a topological order of the tree, so the factor stays
//!    lower triangular), and each column's rows are sorted and split into the run of consecutive
//!    rows below its diagonal, the other rows of its own part, and the rows in the top.
//!
//! The solve ([`super::substitute`]) runs the forward substitution of the two parts side by side
//! (the second part's updates of top rows go to a buffer of its own, added afterwards), the top
//! on one thread, and the backward substitution the other way round.

/// Where each column's entries below the diagonal sit: first a run of consecutive rows right
/// below the diagonal (`j + 1, j + 2, …`: within a supernode, its dense block), then rows listed
/// in `rows`, which the columns of one supernode share: first those in the column's own part,
/// then those in the top. So the solve reads a row index only outside the dense blocks, once per
/// supernode rather than once per entry.
#[derive(Debug, Clone, Default)]
pub(super) struct FactorLayout {
    /// Where each column's values start (one more, the end, after the last column).
    pub col_ptr: Vec<u32>,
    /// Per column, the length of its run of consecutive rows below the diagonal.
    pub run: Vec<u32>,
    /// Per column, where its listed rows start in `rows` (as many as its values after the run).
    pub rows_start: Vec<u32>,
    /// Per column, how many of its listed rows are in its own part (the rest are in the top).
    pub inner: Vec<u32>,
    pub rows: Vec<u32>,
    /// Columns `0..parts[0]` are the first part, `parts[0]..parts[1]` the second, the rest the
    /// top; `[0, 0]` when the factor is not split (everything is top).
    pub parts: [usize; 2],
}

impl FactorLayout {
    pub fn with_capacity(n: usize) -> Self {
        let mut col_ptr = Vec::with_capacity(n + 1);
        col_ptr.push(0);
        Self {
            col_ptr,
            run: Vec::with_capacity(n),
            rows_start: Vec::with_capacity(n),
            inner: Vec::with_capacity(n),
            rows: Vec::new(),
            parts: [0, 0],
        }
    }

    pub fn bytes(&self) -> usize {
        (self.col_ptr.len()
            + self.run.len()
            + self.rows_start.len()
            + self.inner.len()
            + self.rows.len())
            * 4
    }

    /// Column `j`'s listed rows.
    pub fn listed(&self, j: usize) -> &[u32] {
        let len = (self.col_ptr[j + 1] - self.col_ptr[j]) as usize - 1 - self.run[j] as usize;
        &self.rows[self.rows_start[j] as usize..][..len]
    }

    /// Column `j` for a substitution: where its values start (the diagonal's reciprocal, then
    /// `run` values for the rows right below it, then one a listed row), the length of its run,
    /// and its listed rows in its own part and in the top.
    pub fn column(&self, j: usize) -> (usize, usize, &[u32], &[u32]) {
        let (own, top) = self.listed(j).split_at(self.inner[j] as usize);
        (self.col_ptr[j] as usize, self.run[j] as usize, own, top)
    }

    /// Column `j`'s parent in the elimination tree (its first row below the diagonal), `None` for
    /// a root.
    pub fn parent(&self, j: usize) -> Option<usize> {
        if self.run[j] > 0 {
            Some(j + 1)
        } else {
            self.listed(j).iter().map(|&r| r as usize).min()
        }
    }

    /// Rows of the top, which both parts update.
    pub fn top_rows(&self) -> usize {
        self.run.len() - self.parts[1]
    }
}

/// Factors smaller than this (stored values) are not split: the threads' hand-over would cost
/// more than half the solve.
const SPLIT_MIN_VALUES: usize = 50_000;

/// A split is kept only if the longer part plus the top is at most this share of the factor.
const SPLIT_MAX_SPAN: f64 = 0.8;

/// Step 2: which part each column goes to (0, 1, or 2 for the top), or `None` when no split
/// pays off.
pub(super) fn split(layout: &FactorLayout) -> Option<Vec<u8>> {
    let n = layout.run.len();
    let total = *layout.col_ptr.last()? as usize;
    if total < SPLIT_MIN_VALUES {
        return None;
    }
    // step 1: the elimination tree and each subtree's values
    let cost: Vec<usize> = (0..n)
        .map(|j| (layout.col_ptr[j + 1] - layout.col_ptr[j]) as usize)
        .collect();
    let parent: Vec<usize> = (0..n)
        .map(|j| layout.parent(j).unwrap_or(usize::MAX))
        .collect();
    let mut subtree = cost.clone();
    let mut first_child = vec![usize::MAX; n];
    let mut next_sibling = vec![usize::MAX; n];
    let mut roots = Vec::new();
    for j in 0..n {
        match parent[j] {
            p if p == usize::MAX => roots.push(j),
            p if p > j && p < n => {
                subtree[p] += subtree[j];
                next_sibling[j] = first_child[p];
                first_child[p] = j;
            }
            // not a tree in elimination order: leave the factor as it is
            _ => return None,
        }
    }
    // take the top out, largest subtree first, and remember the best point to stop
    let descend = |steps: usize| {
        let mut heap: std::collections::BinaryHeap<(usize, usize)> =
            roots.iter().map(|&r| (subtree[r], r)).collect();
        let (mut top, mut left, mut best) = (0usize, total, (usize::MAX, 0usize));
        let mut taken = Vec::new();
        for step in 0..=steps {
            let Some(&(largest, node)) = heap.peek() else {
                break;
            };
            let span = largest.max(left.div_ceil(2)) + top;
            if span < best.0 {
                best = (span, step);
            }
            if step == steps || top > best.0 {
                break;
            }
            heap.pop();
            taken.push(node);
            top += cost[node];
            left -= cost[node];
            let mut c = first_child[node];
            while c != usize::MAX {
                heap.push((subtree[c], c));
                c = next_sibling[c];
            }
        }
        (best, taken, heap)
    };
    let ((span, steps), _, _) = descend(n);
    if span as f64 > SPLIT_MAX_SPAN * total as f64 {
        return None;
    }
    let (_, taken, heap) = descend(steps);
    // the subtrees left, largest first, each to the lighter part
    let mut part = vec![u8::MAX; n];
    let mut top = 0;
    for node in taken {
        part[node] = 2;
        top += cost[node];
    }
    let mut load = [0usize; 2];
    for (size, root) in heap.into_sorted_vec().into_iter().rev() {
        let k = usize::from(load[1] < load[0]);
        load[k] += size;
        part[root] = k as u8;
    }
    // the span estimated above is a lower bound: check the one dealt
    if (load[0].max(load[1]) + top) as f64 > SPLIT_MAX_SPAN * total as f64 {
        return None;
    }
    // every other column in its subtree root's part (parents come later in elimination order)
    for j in (0..n).rev() {
        if part[j] == u8::MAX {
            part[j] = part[parent[j]];
        }
    }
    Some(part)
}

/// Step 3: the layout, values and permutation with the columns renumbered by `part`
/// (from [`split`]). `values` and `perm` are in the layout's old order.
pub(super) fn relabel(
    layout: &FactorLayout,
    values: &[f64],
    perm: &[u32],
    part: &[u8],
) -> (FactorLayout, Vec<f64>, Vec<u32>) {
    let n = layout.run.len();
    // new → old: part one, part two, then the top, each in the old order
    let old: Vec<usize> = (0..3u8)
        .flat_map(|k| (0..n).filter(move |&j| part[j] == k))
        .collect();
    let mut new_of = vec![0u32; n];
    for (new, &o) in old.iter().enumerate() {
        new_of[o] = new as u32;
    }
    let count = |k: u8| part.iter().filter(|&&p| p == k).count();
    let parts = [count(0), count(0) + count(1)];
    let mut out = FactorLayout::with_capacity(n);
    out.parts = parts;
    let mut vals = Vec::with_capacity(values.len());
    let (mut listed, mut top): (Vec<u32>, Vec<(u32, f64)>) = (Vec::new(), Vec::new());
    for (j, &o) in old.iter().enumerate() {
        let (s, e, d) = (
            layout.col_ptr[o] as usize,
            layout.col_ptr[o + 1] as usize,
            layout.run[o] as usize,
        );
        let end = match part[o] {
            0 => parts[0],
            1 => parts[1],
            _ => n,
        };
        // the old rows ascend and the renumbering keeps their order within the part and within
        // the top, which comes after it: the rows in the part first, then those in the top, ascend
        let rows = (o + 1..o + 1 + d)
            .map(|r| new_of[r])
            .chain(layout.listed(o).iter().map(|&r| new_of[r as usize]));
        let start = vals.len();
        vals.push(values[s]);
        listed.clear();
        top.clear();
        for (r, &v) in rows.zip(&values[s + 1..e]) {
            if (r as usize) < end {
                vals.push(v);
                listed.push(r);
            } else {
                top.push((r, v));
            }
        }
        vals.extend(top.iter().map(|t| t.1));
        listed.extend(top.iter().map(|t| t.0));
        debug_assert!(listed.is_sorted());
        let run = listed
            .iter()
            .enumerate()
            .take_while(|&(k, &r)| (r as usize) == j + 1 + k && (r as usize) < end)
            .count();
        let listed = &listed[run..];
        // share the previous column's rows when they are the same (a supernode)
        let previous = j.checked_sub(1).filter(|&p| out.listed(p) == listed);
        let rows_start = match previous {
            Some(p) => out.rows_start[p],
            None => {
                out.rows.extend_from_slice(listed);
                (out.rows.len() - listed.len()) as u32
            }
        };
        out.run.push(run as u32);
        out.rows_start.push(rows_start);
        out.inner
            .push(listed.iter().filter(|&&r| (r as usize) < end).count() as u32);
        debug_assert_eq!(vals.len() - start, 1 + run + listed.len());
        out.col_ptr.push(vals.len() as u32);
    }
    let perm = old.iter().map(|&o| perm[o]).collect();
    (out, vals, perm)
}
