// Fused neighbourhood search for the CPU: distances, neighbourhood sums and top-k in one pass.
//
// For each test configuration b and neighbourhood p, the k rows i with the smallest
//   Delta_p(b, i) = sum_{slot m} [mask[p, m]] d[index[p, m], i],  d[r, i] = |T_b[r] - P[i, r]|,
// over the training rows i with train_mask[b, i] (every other row counts as +inf), in ascending
// (Delta, i) order: exactly what lax.top_k(-Delta, k) gives, ties to the lower row included.
// Slot 0 is the robot itself; members are added in slot order, as jaxknn.search does (a masked
// slot adds +0, which changes no sum).
//
// How: the training axis is processed in tiles of kTile rows for kGroup test configurations at
// once (each tile of the history is read from memory once for the group; their distances,
// kGroup x n x kTile, stay in the L2 cache). A sample of tiles gives each neighbourhood a bound
// that about max(3k, 128) rows of the whole set are expected to meet; one pass then keeps the
// rows within their bound (checked sixteen at a time, as the sums are made) and selects the k
// best of those. A neighbourhood left with fewer than k is searched again keeping every row, so
// the result never depends on the sample. Nothing (n, N)-sized is written.
//
// Shapes (leading batch dimensions flattened; a batch of one is broadcast):
//   targets (B or 1, n, 2), train_mask (B or 1, N), x and y (n, N), index and slot_mask (n, M)
//   -> rows (B, n, k) int32.

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <vector>

#include "xla/ffi/api/ffi.h"

namespace ffi = xla::ffi;

namespace {

constexpr int64_t kTile = 256;       // training rows per tile
constexpr int64_t kGroup = 4;        // test configurations sharing each read of the history
constexpr int64_t kLanes = 16;       // a tile's rows l, l + 16, l + 32, ... are checked together
constexpr int64_t kSampleEvery = 8;  // tiles 0, 8, 16, ... are the sample for the bounds

template <typename T>
struct Pair {
  T value;
  int32_t row;
  // (value, row) order, ties to the lower row; NaN after +inf (as lax.top_k(-Delta) has it).
  bool operator<(const Pair& other) const {
    if (value < other.value) return true;
    if (value == other.value) return row < other.row;
    if (other.value < value) return false;
    const bool nan = value != value, other_nan = other.value != other.value;  // unordered
    return nan == other_nan ? row < other.row : other_nan;
  }
};

// The distance as XLA's CPU code computes it where the machine has FMA: sqrt(fma(dx, dx, dy^2)).
template <typename T>
inline T distance_of(T dx, T dy) {
#if defined(__FMA__) || defined(__ARM_FEATURE_FMA)
  return std::sqrt(std::fma(dx, dx, dy * dy));
#else
  return std::sqrt(dx * dx + dy * dy);
#endif
}

// The rows kept for one (test configuration, neighbourhood): all rows with Delta <= bound (all
// rows when keep_all). When the buffer is full, nth_element keeps the k best and the bound
// drops to the k-th of them: a row dropped or refused then has k rows before it.
template <typename T>
struct Kept {
  Pair<T>* pair;
  int64_t count;
  T bound;
  bool keep_all;

  void add(T value, int32_t row, int64_t k, int64_t capacity) {
    if (count == capacity) {
      std::nth_element(pair, pair + k - 1, pair + count);
      count = k;
      bound = std::min(bound, pair[k - 1].value);
    }
    pair[count++] = {value, row};
  }
};

// A bound that between `rank` and 2 * rank of the sample's values meet, by bisection (the sample
// is only an estimate: exactness never depends on it). +inf when the sample has too few finite.
template <typename T>
T sample_bound(const T* sample, int64_t size, int64_t rank) {
  T low = 0, high = 0;
  int64_t finite = 0;
  for (int64_t i = 0; i < size; ++i) {
    const bool ok = sample[i] < std::numeric_limits<T>::infinity();
    finite += ok;
    high = ok ? std::max(high, sample[i]) : high;
  }
  if (finite < rank) return std::numeric_limits<T>::infinity();
  for (int step = 0; step < 24; ++step) {
    const T middle = low + (high - low) / 2;
    int64_t below = 0;
    for (int64_t i = 0; i < size; ++i) below += sample[i] <= middle;
    if (below < rank) {
      low = middle;
    } else {
      high = middle;
      if (below <= 2 * rank) break;
    }
  }
  return high;
}

template <typename T>
class GroupSearch {
 public:
  GroupSearch(const T* const* targets, const bool* const* masks, int64_t group, const T* x,
              const T* y, const int32_t* index, const bool* slot_mask, int64_t n,
              int64_t n_rows, int64_t n_slots, int64_t k)
      : targets_(targets), masks_(masks), group_(group), x_(x), y_(y), index_(index),
        slot_mask_(slot_mask), n_(n), n_rows_(n_rows), n_slots_(n_slots), k_(k),
        n_tiles_((n_rows + kTile - 1) / kTile),
        capacity_(std::max<int64_t>(4 * k, 128)) {
    distance_.resize(group * n * kTile);
    training_.resize(group * kTile);
    zero_.assign(kTile, T(0));
    sums_.resize(kTile);
    storage_.resize(group * n * capacity_);
    kept_.resize(group * n);
  }

  void run(int32_t* rows_out) {
    choose_bounds();
    std::vector<int64_t> active(group_ * n_);
    for (int64_t job = 0; job < group_ * n_; ++job) active[job] = job;
    while (!active.empty()) {
      for (int64_t tile = 0; tile < n_tiles_; ++tile) {
        tile_sums(tile, active, [&](int64_t job, const T* sum, int64_t first, int64_t width) {
          Kept<T>& kept = kept_[job];
          if (kept.keep_all) {
            for (int64_t i = 0; i < width; ++i) {
              kept.add(sum[i], static_cast<int32_t>(first + i), k_, capacity_);
            }
            return;
          }
          T lowest[kLanes];  // lane l: the minimum over rows l, l + kLanes, ... (NaN left out)
          for (int64_t l = 0; l < kLanes; ++l) {
            lowest[l] = sum[l] == sum[l] ? sum[l] : std::numeric_limits<T>::infinity();
          }
          for (int64_t i0 = kLanes; i0 < kTile; i0 += kLanes) {
            for (int64_t l = 0; l < kLanes; ++l) {
              lowest[l] = sum[i0 + l] < lowest[l] ? sum[i0 + l] : lowest[l];
            }
          }
          int below = 0;
          for (int64_t l = 0; l < kLanes; ++l) below += lowest[l] <= kept.bound;
          if (below == 0) return;
          for (int64_t l = 0; l < kLanes; ++l) {
            if (!(lowest[l] <= kept.bound)) continue;
            for (int64_t i = l; i < width; i += kLanes) {
              if (sum[i] <= kept.bound) {
                kept.add(sum[i], static_cast<int32_t>(first + i), k_, capacity_);
              }
            }
          }
        });
      }
      std::vector<int64_t> again;  // fewer than k within the bound: keep every row this time
      for (int64_t job : active) {
        if (kept_[job].count >= k_) continue;
        kept_[job] = {kept_[job].pair, 0, std::numeric_limits<T>::infinity(), true};
        again.push_back(job);
      }
      active.swap(again);
    }
    for (int64_t job = 0; job < group_ * n_; ++job) {
      Pair<T>* pair = kept_[job].pair;
      std::nth_element(pair, pair + k_ - 1, pair + kept_[job].count);
      std::sort(pair, pair + k_);
      for (int64_t j = 0; j < k_; ++j) rows_out[job * k_ + j] = pair[j].row;
    }
  }

 private:
  // Delta over one tile (kTile values, +inf past the end) for each job (b * n + p) in `jobs`:
  // visit(job, sums, first row, rows in the tile).
  template <typename Visit>
  void tile_sums(int64_t tile, const std::vector<int64_t>& jobs, Visit&& visit) {
    const T inf = std::numeric_limits<T>::infinity();
    const int64_t start = tile * kTile, width = std::min(kTile, n_rows_ - start);
    for (int64_t b = 0; b < group_; ++b) {
      for (int64_t i = 0; i < kTile; ++i) {  // past the end counts as excluded too
        training_[b * kTile + i] = i < width && masks_[b][start + i];
      }
    }
    const int64_t next = start + kTile < n_rows_ ? start + kTile : -1;
    for (int64_t r = 0; r < n_; ++r) {
      const T* __restrict xr = x_ + r * n_rows_ + start;
      const T* __restrict yr = y_ + r * n_rows_ + start;
      if (next >= 0) {  // each robot's rows of the next tile: n short runs the hardware misses
        const int64_t ahead = std::min(kTile, n_rows_ - next);
        for (int64_t i = 0; i < ahead; i += 64 / sizeof(T)) {
          __builtin_prefetch(x_ + r * n_rows_ + next + i);
          __builtin_prefetch(y_ + r * n_rows_ + next + i);
        }
      }
      for (int64_t b = 0; b < group_; ++b) {
        const T tx = targets_[b][2 * r], ty = targets_[b][2 * r + 1];
        const unsigned char* __restrict use = training_.data() + b * kTile;
        T* __restrict dr = distance_.data() + (b * n_ + r) * kTile;
        for (int64_t i = 0; i < width; ++i) {  // +inf on excluded rows carries into every Delta
          dr[i] = use[i] ? distance_of(xr[i] - tx, yr[i] - ty) : inf;
        }
        for (int64_t i = width; i < kTile; ++i) dr[i] = inf;
      }
    }
    const T* member[8];
    T* __restrict sum = sums_.data();
    for (int64_t job : jobs) {
      const int64_t b = job / n_, p = job % n_;
      const T* tile_of_b = distance_.data() + b * n_ * kTile;
      for (int64_t m0 = 0; m0 < n_slots_; m0 += 8) {  // eight members per pass, in slot order
        for (int64_t j = 0; j < 8; ++j) {
          const int64_t m = m0 + j;
          const bool used = m < n_slots_ && (m == 0 || slot_mask_[p * n_slots_ + m]);
          const int64_t robot = m == 0 ? p : (used ? index_[p * n_slots_ + m] : 0);
          member[j] = used ? tile_of_b + robot * kTile : zero_.data();
        }
        const T* __restrict r0 = member[0];
        const T* __restrict r1 = member[1];
        const T* __restrict r2 = member[2];
        const T* __restrict r3 = member[3];
        const T* __restrict r4 = member[4];
        const T* __restrict r5 = member[5];
        const T* __restrict r6 = member[6];
        const T* __restrict r7 = member[7];
        if (m0 == 0) {
          for (int64_t i = 0; i < kTile; ++i) {
            sum[i] = ((((((r0[i] + r1[i]) + r2[i]) + r3[i]) + r4[i]) + r5[i]) + r6[i]) + r7[i];
          }
        } else {
          for (int64_t i = 0; i < kTile; ++i) {
            sum[i] =
                (((((((sum[i] + r0[i]) + r1[i]) + r2[i]) + r3[i]) + r4[i]) + r5[i]) + r6[i]) + r7[i];
          }
        }
      }
      visit(job, static_cast<const T*>(sum), start, width);
    }
  }

  void choose_bounds() {
    int64_t sample_rows = 0;
    for (int64_t tile = 0; tile < n_tiles_; tile += kSampleEvery) {
      sample_rows += std::min(kTile, n_rows_ - tile * kTile);
    }
    const int64_t expected = std::max<int64_t>(3 * k_, 128);
    const int64_t rank =
        std::min(sample_rows, std::max<int64_t>(1, expected * sample_rows / n_rows_));
    std::vector<T> sample(group_ * n_ * sample_rows);
    std::vector<int64_t> all(group_ * n_);
    for (int64_t job = 0; job < group_ * n_; ++job) all[job] = job;
    int64_t filled = 0;
    for (int64_t tile = 0; tile < n_tiles_; tile += kSampleEvery) {
      tile_sums(tile, all, [&](int64_t job, const T* sum, int64_t, int64_t width) {
        std::copy(sum, sum + width, sample.data() + job * sample_rows + filled);
      });
      filled += std::min(kTile, n_rows_ - tile * kTile);
    }
    for (int64_t job = 0; job < group_ * n_; ++job) {
      const T bound = sample_bound(sample.data() + job * sample_rows, sample_rows, rank);
      kept_[job] = {storage_.data() + job * capacity_, 0, bound,
                    bound == std::numeric_limits<T>::infinity()};
    }
  }

  const T* const* targets_;
  const bool* const* masks_;
  int64_t group_;
  const T *x_, *y_;
  const int32_t* index_;
  const bool* slot_mask_;
  int64_t n_, n_rows_, n_slots_, k_, n_tiles_, capacity_;
  std::vector<T> distance_, zero_, sums_;
  std::vector<unsigned char> training_;
  std::vector<Pair<T>> storage_;
  std::vector<Kept<T>> kept_;
};

template <typename Buffer>
int64_t dim(const Buffer& buffer, int64_t from_end) {
  auto dims = buffer.dimensions();
  return dims[dims.size() - from_end];
}

template <ffi::DataType D>
ffi::Error nearest_rows(ffi::Buffer<D> targets, ffi::Buffer<ffi::PRED> train_mask,
                        ffi::Buffer<D> x, ffi::Buffer<D> y, ffi::Buffer<ffi::S32> index,
                        ffi::Buffer<ffi::PRED> slot_mask, ffi::ResultBuffer<ffi::S32> rows) {
  using T = ffi::NativeType<D>;
  if (x.dimensions().size() < 2 || index.dimensions().size() < 2 ||
      rows->dimensions().size() < 2) {
    return ffi::Error::InvalidArgument("nearest_rows: arrays of rank >= 2 expected");
  }
  const int64_t n = dim(x, 2), n_rows = dim(x, 1), n_slots = dim(index, 1), k = dim(*rows, 1);
  if (n < 1 || n_rows < 1 || n_slots < 1 || k < 1 || k > n_rows) {
    return ffi::Error::InvalidArgument("nearest_rows: needs n, N, M >= 1 and 1 <= k <= N");
  }
  auto count = [](const auto& buffer) { return static_cast<int64_t>(buffer.element_count()); };
  if (count(x) != n * n_rows || count(y) != n * n_rows || count(index) != n * n_slots ||
      count(slot_mask) != n * n_slots) {
    return ffi::Error::InvalidArgument(
        "nearest_rows: the history and the neighbourhoods must not be batched");
  }
  const int64_t target_batch = count(targets) / (2 * n), mask_batch = count(train_mask) / n_rows;
  const int64_t batch = std::max(target_batch, mask_batch);
  if (count(targets) != target_batch * n * 2 || count(train_mask) != mask_batch * n_rows ||
      (target_batch != 1 && target_batch != batch) || (mask_batch != 1 && mask_batch != batch) ||
      count(*rows) != batch * n * k) {
    return ffi::Error::InvalidArgument("nearest_rows: inconsistent shapes");
  }
  for (int64_t j = 0; j < n * n_slots; ++j) {
    const int32_t robot = index.typed_data()[j];
    if (j % n_slots != 0 && slot_mask.typed_data()[j] && (robot < 0 || robot >= n)) {
      return ffi::Error::InvalidArgument("nearest_rows: a neighbour index is out of range");
    }
  }
  for (int64_t first = 0; first < batch; first += kGroup) {
    const int64_t group = std::min(kGroup, batch - first);
    const T* targets_of[kGroup];
    const bool* masks[kGroup];
    for (int64_t b = 0; b < group; ++b) {
      targets_of[b] = targets.typed_data() + (target_batch == 1 ? 0 : (first + b) * n * 2);
      masks[b] = train_mask.typed_data() + (mask_batch == 1 ? 0 : (first + b) * n_rows);
    }
    GroupSearch<T>(targets_of, masks, group, x.typed_data(), y.typed_data(), index.typed_data(),
                   slot_mask.typed_data(), n, n_rows, n_slots, k)
        .run(rows->typed_data() + first * n * k);
  }
  return ffi::Error::Success();
}

// A sweep's grid for one part of the robots (jaxknn.sweep), straight from the search's
// robot-view cumulative counts: for every real job c, k = grid_k[ki], corrector a and robot
// r = robots[j] with code[c, j] >= 0,
//   w' = weights[r] * corrector[a],  c1 = hits[c, r, s, k - 1],  c0 = valid[c, r, s, k - 1] - c1,
//   Gamma_hat_s = c1 / (c1 + w' c0) (0 where that is 0),  Gamma = (sum_s in slot order) / eta[r],
//   bin = #{i : q_i < Gamma},  counts[ki, a, code[c, j], bin] += 1.
// The arithmetic is jaxknn.predict's, rounded as XLA's CPU code rounds it (c1 + w' c0 as one
// fma where the machine has FMA; tested bit for bit), so the counts equal an evaluation's.
//   hits, valid (C, n, M, k_max) int32; weights (C, n); correctors (A,); q (Q,); grid_k (K,),
//   robots (m,), eta (n,) int32; slot_mask (n, M) bool; code (C, m) int32; real (C,) bool
//   -> counts (K, A, G2, Q + 1) int32.
template <typename T>
inline T fused_denominator(T c1, T w, T c0) {
#if defined(__FMA__) || defined(__ARM_FEATURE_FMA)
  return std::fma(w, c0, c1);
#else
  return c1 + w * c0;
#endif
}

// One job of sweep_grid: its counted robots ordered by code (a counting sort), so that each
// code's robots are one contiguous block; their c1, c0 (slot-major) at one k; Gamma at one
// corrector; and for each code, the robots above each q_i counted as one vector reduction
// (no scatter), turned into bin counts: #{bin = b} = #{bin > b - 1} - #{bin > b}.
template <typename T>
class SweepJob {
 public:
  static constexpr int64_t kLongBlock = 48;  // robots per code above which reductions pay

  SweepJob(int64_t n_slots, int64_t m, int64_t n_codes, int64_t n_q)
      : n_slots_(n_slots), m_(m), n_codes_(n_codes), n_q_(n_q), robot_(m), first_(n_codes + 1),
        c1_(n_slots * m), c0_(n_slots * m), use_(n_slots * m), eta_(m), weight_(m), w_(m),
        gamma_(m), above_(n_q), bin_(m) {}

  void order(const int32_t* codes, const int32_t* robots, const int32_t* eta,
             const bool* slot_mask, const T* weights) {
    std::fill(first_.begin(), first_.end(), 0);
    for (int64_t j = 0; j < m_; ++j) {
      if (codes[j] >= 0) ++first_[codes[j] + 1];
    }
    for (int64_t g = 0; g < n_codes_; ++g) first_[g + 1] += first_[g];
    std::vector<int64_t> next(first_.begin(), first_.end() - 1);
    for (int64_t j = 0; j < m_; ++j) {
      if (codes[j] >= 0) robot_[next[codes[j]]++] = robots[j];
    }
    counted_ = first_[n_codes_];
    for (int64_t j = 0; j < counted_; ++j) {
      const int64_t r = robot_[j];
      eta_[j] = static_cast<T>(eta[r]);
      weight_[j] = weights[r];
      for (int64_t s = 0; s < n_slots_; ++s) {
        use_[s * m_ + j] = s == 0 || slot_mask[r * n_slots_ + s];
      }
    }
  }

  void load(const int32_t* hits, const int32_t* valid, int64_t c, int64_t n, int64_t k_max,
            int64_t k) {
    for (int64_t j = 0; j < counted_; ++j) {
      const int64_t base = (c * n + robot_[j]) * n_slots_ * k_max + k;
      for (int64_t s = 0; s < n_slots_; ++s) {
        const T hit = static_cast<T>(hits[base + s * k_max]);
        c1_[s * m_ + j] = hit;
        c0_[s * m_ + j] = static_cast<T>(valid[base + s * k_max]) - hit;
      }
    }
  }

  // Not inlined: inlined into sweep_grid, GCC 12 leaves its loops scalar (8x slower).
  __attribute__((noinline)) void gamma(T corrector) {
    const int64_t count = counted_, m = m_;  // locals: no store below can change them
    T* __restrict w = w_.data();
    T* __restrict g = gamma_.data();
    const T* __restrict weight = weight_.data();
    for (int64_t j = 0; j < count; ++j) w[j] = weight[j] * corrector;
    for (int64_t s = 0; s < n_slots_; ++s) {  // slot 0, the robot itself, always counts
      const T* __restrict one = c1_.data() + s * m;
      const T* __restrict zero = c0_.data() + s * m;
      const unsigned char* __restrict used = use_.data() + s * m;
      if (s == 0) {
        for (int64_t j = 0; j < count; ++j) g[j] = primary(one[j], w[j], zero[j]);
      } else {
        for (int64_t j = 0; j < count; ++j) {
          const T value = primary(one[j], w[j], zero[j]);
          g[j] = g[j] + (used[j] ? value : T(0));
        }
      }
    }
    const T* __restrict eta = eta_.data();
    for (int64_t j = 0; j < count; ++j) g[j] = g[j] / eta[j];
  }

  // c1 / (c1 + w' c0), 0 where the denominator is 0 (jaxknn.predict.primary_probability).
  static inline T primary(T c1, T w, T c0) {
    const T den = fused_denominator(c1, w, c0);
    const T value = c1 / (den > 0 ? den : T(1));
    return den > 0 ? value : T(0);
  }

  // Codes of many robots: one vector reduction per (code, q_i); of few (short loops): each
  // robot's bin in one pass over all robots per q_i, then counted. The same counts.
  void count(const T* q, int32_t* cells) {
    int64_t codes = 0;
    for (int64_t code = 0; code < n_codes_; ++code) codes += first_[code + 1] > first_[code];
    if (counted_ >= kLongBlock * codes) {
      count_by_reduction(q, cells);
    } else {
      count_by_bins(q, cells);
    }
  }

  __attribute__((noinline)) void count_by_reduction(const T* q, int32_t* cells) {
    const int64_t n_bins = n_q_ + 1, n_q = n_q_;
    const T* __restrict g = gamma_.data();
    int32_t* __restrict above = above_.data();
    for (int64_t code = 0; code < n_codes_; ++code) {
      const int64_t begin = first_[code], end = first_[code + 1];
      if (begin == end) continue;
      for (int64_t i = 0; i < n_q; ++i) {
        const T threshold = q[i];
        int32_t sum = 0;
        for (int64_t j = begin; j < end; ++j) sum += threshold < g[j] ? 1 : 0;
        above[i] = sum;
      }
      int32_t* cell = cells + code * n_bins;
      int32_t before = static_cast<int32_t>(end - begin);
      for (int64_t b = 0; b < n_q; ++b) {
        cell[b] += before - above[b];
        before = above[b];
      }
      cell[n_q] += before;
    }
  }

  __attribute__((noinline)) void count_by_bins(const T* q, int32_t* cells) {
    const int64_t n_bins = n_q_ + 1, n_q = n_q_, count = counted_;
    const T* __restrict g = gamma_.data();
    int32_t* __restrict bin = bin_.data();
    for (int64_t j = 0; j < count; ++j) bin[j] = 0;
    for (int64_t i = 0; i < n_q; ++i) {  // bin = #{i : q_i < Gamma}, one vector pass per q_i
      const T threshold = q[i];
      for (int64_t j = 0; j < count; ++j) bin[j] += threshold < g[j] ? 1 : 0;
    }
    for (int64_t code = 0; code < n_codes_; ++code) {
      int32_t* cell = cells + code * n_bins;
      for (int64_t j = first_[code]; j < first_[code + 1]; ++j) ++cell[bin[j]];
    }
  }

 private:
  int64_t n_slots_, m_, n_codes_, n_q_, counted_ = 0;
  std::vector<int64_t> robot_, first_;
  std::vector<T> c1_, c0_;
  std::vector<unsigned char> use_;
  std::vector<T> eta_, weight_, w_, gamma_;
  std::vector<int32_t> above_, bin_;
};

template <ffi::DataType D>
ffi::Error sweep_grid(ffi::Buffer<ffi::S32> hits, ffi::Buffer<ffi::S32> valid,
                      ffi::Buffer<D> weights, ffi::Buffer<D> correctors, ffi::Buffer<D> q,
                      ffi::Buffer<ffi::S32> grid_k, ffi::Buffer<ffi::S32> robots,
                      ffi::Buffer<ffi::S32> eta, ffi::Buffer<ffi::PRED> slot_mask,
                      ffi::Buffer<ffi::S32> code, ffi::Buffer<ffi::PRED> real,
                      ffi::ResultBuffer<ffi::S32> counts) {
  using T = ffi::NativeType<D>;
  auto h = hits.dimensions();
  auto out = counts->dimensions();
  if (h.size() != 4 || out.size() != 4) {
    return ffi::Error::InvalidArgument("sweep_grid: hits (C, n, M, k_max), counts rank 4");
  }
  const int64_t jobs = h[0], n = h[1], n_slots = h[2], k_max = h[3];
  const int64_t n_k = grid_k.element_count(), n_a = correctors.element_count();
  const int64_t m = robots.element_count(), n_q = q.element_count();
  const int64_t n_codes = out[2], n_bins = out[3];
  if (out[0] != n_k || out[1] != n_a || n_bins != n_q + 1 ||
      static_cast<int64_t>(valid.element_count()) != jobs * n * n_slots * k_max ||
      static_cast<int64_t>(weights.element_count()) != jobs * n ||
      static_cast<int64_t>(code.element_count()) != jobs * m ||
      static_cast<int64_t>(real.element_count()) != jobs ||
      static_cast<int64_t>(eta.element_count()) != n ||
      static_cast<int64_t>(slot_mask.element_count()) != n * n_slots) {
    return ffi::Error::InvalidArgument("sweep_grid: inconsistent shapes");
  }
  for (int64_t i = 0; i < n_k; ++i) {
    if (grid_k.typed_data()[i] < 1 || grid_k.typed_data()[i] > k_max) {
      return ffi::Error::InvalidArgument("sweep_grid: k outside 1..k_max");
    }
  }
  for (int64_t j = 0; j < m; ++j) {
    if (robots.typed_data()[j] < 0 || robots.typed_data()[j] >= n) {
      return ffi::Error::InvalidArgument("sweep_grid: robot index out of range");
    }
  }
  const T* qs = q.typed_data();
  for (int64_t i = 1; i < n_q; ++i) {
    if (!(qs[i - 1] < qs[i])) return ffi::Error::InvalidArgument("sweep_grid: q not ascending");
  }
  for (int64_t c = 0; c < jobs; ++c) {
    for (int64_t j = 0; j < m; ++j) {
      if (code.typed_data()[c * m + j] >= n_codes) {
        return ffi::Error::InvalidArgument("sweep_grid: code out of range");
      }
    }
  }
  int32_t* total = counts->typed_data();
  std::fill(total, total + n_k * n_a * n_codes * n_bins, 0);
  SweepJob<T> job(n_slots, m, n_codes, n_q);
  for (int64_t c = 0; c < jobs; ++c) {
    if (!real.typed_data()[c]) continue;
    job.order(code.typed_data() + c * m, robots.typed_data(), eta.typed_data(),
              slot_mask.typed_data(), weights.typed_data() + c * n);
    for (int64_t ki = 0; ki < n_k; ++ki) {
      job.load(hits.typed_data(), valid.typed_data(), c, n, k_max, grid_k.typed_data()[ki] - 1);
      for (int64_t a = 0; a < n_a; ++a) {
        job.gamma(correctors.typed_data()[a]);
        job.count(qs, total + (ki * n_a + a) * n_codes * n_bins);
      }
    }
  }
  return ffi::Error::Success();
}

}  // namespace

#define JAXKNN_NEAREST_BINDING(D)          \
  ffi::Ffi::Bind()                         \
      .Arg<ffi::Buffer<D>>()               \
      .Arg<ffi::Buffer<ffi::PRED>>()       \
      .Arg<ffi::Buffer<D>>()               \
      .Arg<ffi::Buffer<D>>()               \
      .Arg<ffi::Buffer<ffi::S32>>()        \
      .Arg<ffi::Buffer<ffi::PRED>>()       \
      .Ret<ffi::Buffer<ffi::S32>>()

XLA_FFI_DEFINE_HANDLER_SYMBOL(JaxknnNearestF32, nearest_rows<ffi::F32>,
                              JAXKNN_NEAREST_BINDING(ffi::F32));
XLA_FFI_DEFINE_HANDLER_SYMBOL(JaxknnNearestF64, nearest_rows<ffi::F64>,
                              JAXKNN_NEAREST_BINDING(ffi::F64));

#define JAXKNN_SWEEP_BINDING(D)            \
  ffi::Ffi::Bind()                         \
      .Arg<ffi::Buffer<ffi::S32>>()        \
      .Arg<ffi::Buffer<ffi::S32>>()        \
      .Arg<ffi::Buffer<D>>()               \
      .Arg<ffi::Buffer<D>>()               \
      .Arg<ffi::Buffer<D>>()               \
      .Arg<ffi::Buffer<ffi::S32>>()        \
      .Arg<ffi::Buffer<ffi::S32>>()        \
      .Arg<ffi::Buffer<ffi::S32>>()        \
      .Arg<ffi::Buffer<ffi::PRED>>()       \
      .Arg<ffi::Buffer<ffi::S32>>()        \
      .Arg<ffi::Buffer<ffi::PRED>>()       \
      .Ret<ffi::Buffer<ffi::S32>>()

XLA_FFI_DEFINE_HANDLER_SYMBOL(JaxknnSweepGridF32, sweep_grid<ffi::F32>,
                              JAXKNN_SWEEP_BINDING(ffi::F32));
XLA_FFI_DEFINE_HANDLER_SYMBOL(JaxknnSweepGridF64, sweep_grid<ffi::F64>,
                              JAXKNN_SWEEP_BINDING(ffi::F64));
