/* kernels.c's threads: per-thread scratch memory, a small pool that runs one job's parts side
 * by side, and a barrier for the parts of one job. Included once, by kernels.c. */
/* Scratch memory per thread, grown as needed and kept between calls. */
static __thread float *scratch;
static __thread size_t scratch_size;

static float *get_scratch(size_t n) {
    if (n > scratch_size) {
        free(scratch);
        scratch = malloc(n * sizeof(float));
        scratch_size = scratch ? n : 0;
    }
    return scratch;
}

/* A small pool of threads: run_parallel(fn, arg, n) runs fn(arg, 0..n-1), part 0 on the caller
 * and the others on workers, and returns when all are done. Between jobs a worker polls for
 * WAIT_NS, yielding its core to any other thread that wants it (waking a sleeping thread costs
 * tens of microseconds, a rollout step's forward pass about a hundred), and then sleeps. */
#define MAX_THREADS 64
#define WAIT_NS 2000000L

static struct {
    pthread_mutex_t run, lock;
    pthread_cond_t wake;
    pthread_t thread[MAX_THREADS];
    int n_workers;
    atomic_uint generation;
    atomic_int pending, ready;
    void (*fn)(void *, int);
    void *arg;
    int n_parts;
} pool = {.run = PTHREAD_MUTEX_INITIALIZER,
           .lock = PTHREAD_MUTEX_INITIALIZER,
           .wake = PTHREAD_COND_INITIALIZER};

static inline void cpu_relax(void) {
#if defined(__x86_64__) || defined(__i386__)
    __builtin_ia32_pause();
#elif defined(__aarch64__)
    __asm__ volatile("yield");
#endif
}

static void *worker(void *id_ptr) {
    int id = (int)(intptr_t)id_ptr;
    unsigned seen = atomic_load(&pool.generation);
    atomic_fetch_add(&pool.ready, 1); /* set_threads waits for this: no job starts before */
    for (;;) {
        unsigned now;
        struct timespec since, t;
        clock_gettime(CLOCK_MONOTONIC, &since);
        for (int spin = 1; (now = atomic_load(&pool.generation)) == seen; spin++) {
            cpu_relax();
            if (spin % 64) continue;
            sched_yield();
            clock_gettime(CLOCK_MONOTONIC, &t);
            if ((t.tv_sec - since.tv_sec) * 1000000000L + (t.tv_nsec - since.tv_nsec) > WAIT_NS) {
                pthread_mutex_lock(&pool.lock);
                while (atomic_load(&pool.generation) == seen) pthread_cond_wait(&pool.wake, &pool.lock);
                pthread_mutex_unlock(&pool.lock);
            }
        }
        seen = now;
        if (id < pool.n_parts) pool.fn(pool.arg, id);
        atomic_fetch_sub(&pool.pending, 1);
    }
    return NULL;
}

/* After fork the child has no workers: start afresh. */
static void pool_after_fork(void) {
    pthread_mutex_init(&pool.run, NULL);
    pthread_mutex_init(&pool.lock, NULL);
    pthread_cond_init(&pool.wake, NULL);
    pool.n_workers = 0;
    atomic_store(&pool.ready, 0);
}

static void register_fork(void) { pthread_atfork(NULL, NULL, pool_after_fork); }

/* Start workers for n threads in all (the caller's among them); returns how many of those n
 * there are. */
int set_threads(int n) {
    static pthread_once_t once = PTHREAD_ONCE_INIT;
    pthread_once(&once, register_fork);
    pthread_mutex_lock(&pool.run);
    n = n < 1 ? 1 : n > MAX_THREADS ? MAX_THREADS : n;
    while (pool.n_workers < n - 1) {
        if (pthread_create(&pool.thread[pool.n_workers], NULL, worker,
                           (void *)(intptr_t)(pool.n_workers + 1)))
            break;
        pthread_detach(pool.thread[pool.n_workers]);
        pool.n_workers++;
    }
    while (atomic_load(&pool.ready) < pool.n_workers) cpu_relax();
    int usable = n < pool.n_workers + 1 ? n : pool.n_workers + 1; /* workers are never stopped */
    pthread_mutex_unlock(&pool.run);
    return usable;
}

static void run_parallel(void (*fn)(void *, int), void *arg, int n_parts) {
    if (n_parts <= 1) {
        fn(arg, 0);
        return;
    }
    pthread_mutex_lock(&pool.run); /* one job at a time */
    int workers = pool.n_workers;
    pool.fn = fn, pool.arg = arg, pool.n_parts = n_parts;
    atomic_store(&pool.pending, workers);
    pthread_mutex_lock(&pool.lock);
    atomic_fetch_add(&pool.generation, 1);
    pthread_cond_broadcast(&pool.wake);
    pthread_mutex_unlock(&pool.lock);
    fn(arg, 0);
    for (int part = workers + 1; part < n_parts; part++) fn(arg, part); /* more parts than workers */
    for (int spin = 1; atomic_load(&pool.pending) > 0; spin++)
        if (spin % 64) cpu_relax();
        else sched_yield(); /* the worker may be waiting for this core */
    pthread_mutex_unlock(&pool.run);
}

/* Threads of one job wait here for each other (n of them). */
typedef struct {
    atomic_int count, phase;
} Barrier;

static void barrier_wait(Barrier *b, int n) {
    int phase = atomic_load(&b->phase);
    if (atomic_fetch_add(&b->count, 1) == n - 1) {
        atomic_store(&b->count, 0);
        atomic_fetch_add(&b->phase, 1);
        return;
    }
    for (int spin = 1; atomic_load(&b->phase) == phase; spin++)
        if (spin % 64) cpu_relax();
        else sched_yield();
}
