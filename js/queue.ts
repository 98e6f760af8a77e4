/**
 * Runs async tasks one after another, in call order. The wasm estimator refuses overlapping calls
 * (`BUSY`: WebGPU read-backs suspend a call midway), so every estimator serialises its calls here;
 * this queue is what makes an overlapping call equal to the same call made alone.
 */
export class SerialQueue {
  #tail: Promise<unknown> = Promise.resolve();
  #queued = 0;

  /**
   * Runs `task` after every task queued before it has settled. On an idle queue it starts at
   * once (synchronously), so "running" and "waiting" are decided by call order alone.
   */
  run<T>(task: () => Promise<T>): Promise<T> {
    const result = this.#queued === 0 ? (async () => task())() : this.#tail.then(task);
    this.#queued++;
    const settled = () => {
      this.#queued--;
    };
    this.#tail = result.then(settled, settled);
    return result;
  }

  /** Resolves once every task queued so far has settled. */
  drain(): Promise<void> {
    return this.#tail.then(() => undefined);
  }
}
